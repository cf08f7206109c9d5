"""Hook specifications of robotstack (pluggy marker ``robotstack``).

Every hook is named ``robotstack_*``, is typed, and says when it is called and what it may return.
Built-in localizers register through these hooks exactly as third-party plugins do. Plugins
implement them with :data:`hookimpl` (also ``robotstack.hookimpl``); the host calls them only
through the typed facade in :mod:`robotstack.plugins`, which sits beside this module.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import pluggy

if TYPE_CHECKING:  # the annotations only; importing robotstack.hookimpl stays light
    from robotstack.localizer_contract import RegisterInput, RegisterLocalizer

PROJECT_NAME = "robotstack"

hookspec = pluggy.HookspecMarker(PROJECT_NAME)
hookimpl = pluggy.HookimplMarker(PROJECT_NAME)


@hookspec
def robotstack_register_localizers(register: RegisterLocalizer) -> None:
    """Register localizer types.

    Called for each plugin, after its ``robotstack_register_inputs``, whenever the plugin manager
    collects registrations: the first time it is asked for localizers or input types after a
    plugin was registered (so again after each later registration). Call
    ``register(name, factory, kind=..., inputs=(...), description=...)`` once per localizer type.
    ``name`` must match ``[a-z0-9][a-z0-9_.-]*`` and be unique across all plugins; the host rejects
    a duplicate or invalid name and reports it against the plugin. ``inputs`` names the input
    streams the localizer consumes (built-in ones or ones registered through
    ``robotstack_register_inputs``). Returns nothing.
    """


@hookspec
def robotstack_register_inputs(register: RegisterInput) -> None:
    """Register derived input types.

    Called for each plugin, before its ``robotstack_register_localizers``, whenever the plugin
    manager collects registrations (see there). Call
    ``register(name, description=..., requires=(...), factory=...)`` to declare an input stream
    derived from other inputs, e.g. ORB features from the stereo frame. The runtime builds the
    deriver with ``factory(context)`` once per run and calls it once per new frame; every localizer
    that declared the input shares the result. Names follow the localizer name rules and must be
    unique. Returns nothing.
    """
