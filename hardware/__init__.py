"""The real backend of the cell interface, in LeRobot's layering: the SSC-32 driver (`ssc32`), servo
calibration as data (`calibration`), both arms in joint space (`servo_arms`), camera devices (`camera`),
the real cell (`real_cell`), and the jobs over it: `deploy/` (a policy on the real or the virtual cell),
`doctor` and `doctor_checks` (bring-up checks), `identify`, camera calibration files and `dualarm look`.

It imports `dualarm_sim` (the cell interface, the envs, perception) and never MuJoCo on the real cell's
path: only the virtual cell (`virtual_cell`, a virtual SSC-32 on a pty and the rendered camera) and the
arm fit's gravity sag reach the physics backend, inside the functions that need it. Never `training`: a
policy is passed in.
"""
