"""YAMAHA Joy Unit X drive over CAN: protocol profiles as data, codec, host driver, wheel
odometry and a simulator peer.

Public API::

    from robotstack.drivers.joyunit import (
        load_profile, Profile, ProfileCodec, WheelFeedback, DriveStatus, WheelOdometry,
        JoyUnitDriver, JoyUnitSimulator, SimNoise, SimFaults, open_bus,
    )
"""

from robotstack.drivers.joyunit.bus import open_bus
from robotstack.drivers.joyunit.codec import MalformedFrameError, ProfileCodec
from robotstack.drivers.joyunit.driver import JoyUnitDriver, TickResult
from robotstack.drivers.joyunit.feedback import (
    BatteryReading,
    DriveStatus,
    WheelCommand,
    WheelFeedback,
)
from robotstack.drivers.joyunit.odometry import WheelOdometry
from robotstack.drivers.joyunit.profile import (
    DEFAULT_PROFILE,
    Profile,
    builtin_profiles,
    load_profile,
)
from robotstack.drivers.joyunit.simulator import JoyUnitSimulator, SimFaults, SimNoise

__all__ = [
    "DEFAULT_PROFILE",
    "BatteryReading",
    "DriveStatus",
    "JoyUnitDriver",
    "JoyUnitSimulator",
    "MalformedFrameError",
    "Profile",
    "ProfileCodec",
    "SimFaults",
    "SimNoise",
    "TickResult",
    "WheelCommand",
    "WheelFeedback",
    "WheelOdometry",
    "builtin_profiles",
    "load_profile",
    "open_bus",
]
