"""The payloads of the distributed key space (:mod:`robotstack.keyspace` names the keys): their
schemas and codec, one module per key-space version (:mod:`robotstack.payloads.v1`).

A room of its own because the codec is built on a schema library (msgspec), which core may not
import; it imports only core and msgspec, and the Zenoh bridge (runtime) and the
``zenoh-remote`` localizer import it.
"""
