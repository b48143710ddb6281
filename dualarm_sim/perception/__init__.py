"""Perception: camera frames -> poses, for the simulator and the real cell alike.

One implementation of everything a controller senses: the block's pose (`block`), through the pinhole
camera model (`camera_model`). It imports numpy, scipy and OpenCV only, never MuJoCo or a camera
driver: the simulator feeds it rendered frames, the real cell (`hardware.camera`) captured ones.
Of this package it imports the base (config, errors) and the task only; `marker_sheet` lays the printed
cards out on a sheet.
"""
