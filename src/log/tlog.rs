//! MAVLink telemetry logs (`.tlog`): big-endian microsecond timestamp + raw frame.
