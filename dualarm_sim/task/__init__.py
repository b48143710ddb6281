"""The paper's discrete task: the arms' level-gripper kinematics, the open-loop moves, the grid workspace,
the hand-over rules, the kinematic noise and the exact planner.

Pure numpy on the cell's config: it imports only the package's base (config, errors), never perception,
MuJoCo, the cell interface or anything above them.
"""
