"""DUPLO dimensions that cell.toml does not give (it gives the brick's outer size).

The MJCF brick and vision share them.
"""

STUD_DIAMETER = 0.0094
STUD_HEIGHT = 0.0045
WALL = 0.0016  # side walls and top of the hollow brick
