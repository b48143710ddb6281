"""The fitted models of sensing: the fast sensing path's statistical model (`sensing_model`), its fit to
rendered episodes (`sensing_fit`), the kinematic noise profile's fit to randomized physics (`noise_fit`),
and the jobs that collect, fit, write and check them (`fitting`).

`sensing_model` sits with the models below the envs (it imports the base, perception and the physics
randomization); the fits run episodes, so they may import everything below the experiments and the
experiments' evaluation and plots, never training or hardware.
"""
