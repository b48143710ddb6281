"""Both arms' servos on one SSC-32, in joint space: the robot layer above the driver.

`ServoArms` turns joint angles and finger gaps into pulses through the
calibration (`hardware.calibration.Calibration.pulses`, the only way they are
turned) and sends them with the driver's limits (`hardware.ssc32.SSC32`). The
same object drives the real cell (`port="/dev/ttyUSB0"`) and the virtual one
(`port=VirtualSSC32(...).port`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from dualarm_sim.config import CellConfig
from hardware.calibration import Calibration, load_calibration
from hardware.ssc32 import SSC32, GroupMove


class ServoArms:
    """connect / home / write / wait / read / disconnect for the two arms of `config`."""

    def __init__(
        self,
        config: CellConfig,
        port: str,
        calibration: Calibration | None = None,
        *,
        joint_speed: float | None = None,
        **options: Any,
    ) -> None:
        self.config = config
        self.calibration = calibration if calibration is not None else load_calibration(config)
        # The simulated servos' speed by default: the real cell then moves as the one the policy was checked in.
        speed = config.physics.servo.speed if joint_speed is None else joint_speed
        self.driver = SSC32(self.calibration.driver_config(port, speed, **options))

    def connect(self) -> None:
        self.driver.connect()

    def disconnect(self) -> None:
        self.driver.disconnect()

    def __enter__(self) -> ServoArms:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.disconnect()

    def home(self, arm: int, q: ArrayLike, gap: float | None = None) -> GroupMove:
        """The first pulses after power-up: each servo turns at its own speed (see SSC32.home)."""
        return self.driver.home(self.calibration.pulses(arm, q, gap))

    def write(
        self, arm: int, q: ArrayLike | None = None, gap: float | None = None, time_ms: int | None = None
    ) -> GroupMove:
        """Move `arm` to joint angles q (rad) and/or finger gap (m) in one group move, within every limit."""
        return self.driver.move(self.calibration.pulses(arm, q, gap), time_ms)

    def wait(self, timeout: float | None = None) -> None:
        self.driver.wait(timeout)

    def read(self, arm: int) -> tuple[np.ndarray, float | None]:
        """Where the controller holds `arm`: joint angles (rad, NaN where a servo is off) and finger gap (m).

        What the SSC-32 sends (10 us resolution: about 0.9 deg), not where the joints are: hobby
        servos report nothing back.
        """
        channels = self.calibration.channels[arm]
        return self.calibration.angles(arm, self.driver.query_pulses(channels))
