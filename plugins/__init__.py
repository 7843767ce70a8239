"""pneumo's own plugins: valve models, friction models, backends, controllers and trajectories."""
