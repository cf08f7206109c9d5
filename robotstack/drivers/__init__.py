"""Hardware drivers: the Joy Unit X drive (CAN) and the ZED2 camera (UVC)."""
