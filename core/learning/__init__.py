"""Learned models: the surrogate N_sim, the error network N_err and their combination."""
