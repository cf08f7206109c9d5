"""Opening a Zenoh session the way robotstack uses them (optional extra ``robotstack[zenoh]``).

A session is built from the stack's safe defaults, with the user's Zenoh configuration file
(JSON5, Zenoh's own format: TLS, user/password authentication, access control, ...) merged over
them and the endpoints given in code or on the command line over both:

- ``mode`` is ``peer`` unless the file sets it;
- the session listens nowhere and connects nowhere unless the file or the caller names endpoints
  (Zenoh's own default would listen on every interface);
- multicast scouting is always off: a file that turns it on is rejected, so nothing leaves the
  hosts the user names.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from robotstack.errors import ConfigError

#: Keys set to these values unless the configuration file sets them itself.
SAFE_DEFAULTS: dict[str, object] = {
    "mode": "peer",
    "listen/endpoints": [],
    "connect/endpoints": [],
}
MULTICAST_SCOUTING = "scouting/multicast/enabled"


def _zenoh() -> Any:
    try:
        import zenoh
    except ImportError as exc:
        raise ConfigError(
            "Zenoh support needs the extra: pip install 'robotstack[zenoh]'", source="zenoh"
        ) from exc
    return zenoh


def session_config(
    *,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    config_file: str | Path | None = None,
) -> Any:
    """The ``zenoh.Config`` of :func:`open_session` (see the module docstring for the layers).

    Raises :class:`ConfigError` naming the file when it cannot be read, is not a valid Zenoh
    configuration, or turns multicast scouting on.
    """
    zenoh = _zenoh()
    zenoh_default = zenoh.Config()
    if config_file is None:
        config = zenoh.Config()
    else:
        path = Path(config_file)
        if not path.is_file():
            raise ConfigError("Zenoh configuration file not found", source=str(path))
        try:
            config = zenoh.Config.from_file(str(path))
        except zenoh.ZError as exc:
            raise ConfigError(f"not a valid Zenoh configuration: {exc}", source=str(path)) from exc
        if json.loads(config.get_json(MULTICAST_SCOUTING)) is True:
            raise ConfigError(
                "robotstack keeps multicast scouting off: name the endpoints instead",
                source=str(path),
                field=MULTICAST_SCOUTING.replace("/", "."),
            )
    for key, value in SAFE_DEFAULTS.items():
        if config.get_json(key) == zenoh_default.get_json(key):
            config.insert_json5(key, json.dumps(value))
    config.insert_json5(MULTICAST_SCOUTING, "false")
    if listen:
        config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect:
        config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return config


def open_session(
    *,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    config_file: str | Path | None = None,
) -> Any:
    """A Zenoh session on the safe defaults, ``config_file`` (JSON5) merged over them, and the
    given endpoints (e.g. ``tcp/127.0.0.1:7447``, ``tls/chair1.lab:7447``) over both.

    Raises :class:`ConfigError` for a bad configuration file, naming it, and when the session
    cannot be opened (an endpoint in use, a certificate that does not load).
    """
    zenoh = _zenoh()
    config = session_config(listen=listen, connect=connect, config_file=config_file)
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        where = str(config_file) if config_file is not None else "zenoh"
        raise ConfigError(f"cannot open the Zenoh session: {exc}", source=where) from exc
