"""MAVLink transport (pymavlink): ArduPilot and PX4 flight controllers.

``MavlinkDriver`` streams HIGHRES_IMU (or SCALED_IMU*/RAW_IMU) and reads/writes
calibration parameters; ``ArdupilotConvention`` / ``Px4Convention`` describe
how each firmware stores a calibration.
"""

from drivers.mavlink.convention import ArdupilotConvention, Px4Convention, find_px4_slot
from drivers.mavlink.driver import MavlinkDriver

__all__ = ["ArdupilotConvention", "MavlinkDriver", "Px4Convention", "find_px4_slot"]
