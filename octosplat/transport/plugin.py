"""Registers the core transports: in-process (and Zenoh when its module loads)."""

from octosplat import hookimpl


@hookimpl
def octosplat_register_transports(register):
    from octosplat.transport.inprocess import InProcessTransport

    register(InProcessTransport)
    from octosplat.transport.zenoh_transport import ZenohTransport

    register(ZenohTransport)
