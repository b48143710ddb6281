"""The cell interface (`interface.Cell`: the pick-and-place, guided or open loop, the park and hand-eye
calibration, written once over any backend), the arm fit behind self-calibration and identification, and
the cell file those write.

It may import the base, the task, perception and the physics backend's cell model (the arm fit compiles
one, lazily); never the envs, the backends' cells, the experiments, training or hardware.
"""
