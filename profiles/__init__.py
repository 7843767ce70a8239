"""The shipped profiles (YAML). Installed as the package ``pneumo_profiles``."""
