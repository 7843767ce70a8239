"""Position controllers."""
