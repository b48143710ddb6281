"""The MuJoCo backend of the cell interface: arms, block and table composed from the CellConfig (`cell_scene`)."""
