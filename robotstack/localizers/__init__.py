"""The built-in localizers: wheel odometry, the visual sparse map, remote estimates over Zenoh.

They register through core's hooks (:mod:`robotstack.hookspecs`) and implement core's localizer
contract (:mod:`robotstack.localizer_contract`), as third-party plugins do.
"""
