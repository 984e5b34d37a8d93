"""Behaviour data: the simulated robots, their attributes, the generator, dataset files and their coverage."""
