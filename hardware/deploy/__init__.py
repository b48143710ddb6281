"""`dualarm deploy`: a policy on the real cell or a virtual one. Its settings (`settings`), the virtual rig
(`rig`), the run over a task set (`run`), the session that opens the cell and drives the run (`session`),
the run's JSON-lines log (`log`) and its Rerun recording (`record`).

It may import `dualarm_sim` (the cell interface, the envs, perception) and the rest of `hardware`; never
MuJoCo on the real cell's path: the rig reaches the physics backend inside its constructor, the recording
draws with `dualarm_sim.experiments.overlays` alone.
"""
