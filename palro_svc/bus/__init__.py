"""The bus layer: the only code that touches zenoh.

Every palro process builds its session here (`BusConfig` -> `open_session`)
and moves messages with these helpers, so no service repeats encoding,
decoding, error replies or the counting of bad messages:

- `session`: joining the bus (mode, endpoints, zenoh JSON5 file), liveliness;
- `codec`: QoS classes, the payload encoding, refused-input counting;
- `pubsub`: typed publishers and subscribers, the newest-sample holder;
- `query`: typed queryables and calls, errors mapped to domain errors;
- `keys`: every key expression of the contract;
- `service`: the services, and the one way each is run.
"""

from palro_svc.bus.codec import CONTROL, EVENT, STATE, STATUS, QoS, Refusals, decode, encoding_of
from palro_svc.bus.pubsub import Latest, TypedPublisher, publisher, subscribe, subscribe_latest
from palro_svc.bus.query import Served, call, serve
from palro_svc.bus.service import SERVICES, ServiceContext, ServiceSpec, run_service, running_hint, stack_services
from palro_svc.bus.session import (
    DEFAULT_ROUTER,
    MODES,
    BusConfig,
    alive_keys,
    check_endpoint,
    declare_alive,
    open_session,
    watch_alive,
)

__all__ = [
    "CONTROL", "EVENT", "STATE", "STATUS", "QoS", "Refusals", "decode", "encoding_of",
    "Latest", "TypedPublisher", "publisher", "subscribe", "subscribe_latest",
    "Served", "call", "serve",
    "SERVICES", "ServiceContext", "ServiceSpec", "run_service", "running_hint", "stack_services",
    "DEFAULT_ROUTER", "MODES", "BusConfig", "alive_keys", "check_endpoint", "declare_alive", "open_session", "watch_alive",
]
