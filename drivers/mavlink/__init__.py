"""MAVLink transport (pymavlink): ArduPilot and PX4 flight controllers.

``MavlinkDriver`` streams every IMU of the vehicle (HIGHRES_IMU / SCALED_IMU* /
RAW_IMU, one batch per IMU, board rotation and correction un-applied), reads and
writes calibration parameters, reboots the vehicle and asks its pre-arm verdict;
``ArdupilotConvention`` / ``Px4Convention`` describe how each firmware stores a
calibration, with the documented ranges of ``param_meta``.
"""

from drivers.mavlink.convention import ArdupilotConvention, Px4Convention, find_px4_slot
from drivers.mavlink.driver import MavlinkDriver

__all__ = ["ArdupilotConvention", "MavlinkDriver", "Px4Convention", "find_px4_slot"]
