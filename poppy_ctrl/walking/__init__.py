"""Walking: footsteps -> CoM/ZMP plan -> swing feet -> whole-body tracking -> checked joint trajectories."""
