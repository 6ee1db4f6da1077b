"""IMU calibration station: stream a device, guide poses, fit, write back, verify, record."""

__version__ = "0.1.0"
