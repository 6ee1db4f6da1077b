"""CAN transport (python-can): DroneCAN IMU nodes and DBC-described custom IMUs.

``CanDriver(spec)`` (the registry's ``drivers.can:CanDriver``) dispatches on the
device string's ``protocol=dronecan|dbc``:

    can:virtual:0?protocol=dronecan&node=42
    can:socketcan:can0?dbc=configs/can/imu.dbc&map=configs/can/imu.toml

See drivers/can/base.py for common options, dronecan_driver.py and
dbc_driver.py for each protocol, convention.py for how the nodes store their
calibration.
"""

from drivers.can.base import CanDriver
from drivers.can.convention import CanImuConvention

__all__ = ["CanDriver", "CanImuConvention"]
