"""Opening a Zenoh session the way robotstack uses them (optional extra ``robotstack[zenoh]``)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

from robotstack.errors import ConfigError


def open_session(*, listen: Sequence[str] = (), connect: Sequence[str] = ()) -> Any:
    """A Zenoh peer session with multicast scouting off and the given endpoints
    (e.g. ``tcp/127.0.0.1:7447``)."""
    try:
        import zenoh
    except ImportError as exc:
        raise ConfigError(
            "Zenoh support needs the extra: pip install 'robotstack[zenoh]'", source="zenoh"
        ) from exc
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps("peer"))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return zenoh.open(config)
