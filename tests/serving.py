"""A helper the tests share: a simulator server running in a thread for the length of a block."""

import contextlib
import threading
from collections.abc import Iterator

from sim_vehicle.server import SimVehicleServer


@contextlib.contextmanager
def served(server: SimVehicleServer) -> Iterator[SimVehicleServer]:
    """Run ``server`` in a thread; stop and close it after the block (and check it stopped)."""
    stop = threading.Event()
    thread = threading.Thread(target=server.run, args=(stop,), daemon=True)
    thread.start()
    try:
        yield server
    finally:
        stop.set()
        thread.join(5.0)
        server.close()
    assert not thread.is_alive()
