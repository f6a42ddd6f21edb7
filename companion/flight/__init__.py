"""The flight core: one control cycle, the phases and every transition, the estimate's start, the
camera-loss failsafe and fault handling, with no sockets, no Zenoh and no wall clock.

It takes what the vehicle sends (the measurements of :mod:`companion.mavlink.measurements`) and
returns what to do: the input to send, and actions (:mod:`companion.flight.actions`: commands,
events, the prediction to share). The daemon (:mod:`companion.daemon`) drives it over a real link,
and the in-process runners (``lqgo batch``, ``lqgo campaign``, the fleet batch, ``lqgo bench``)
drive the very same core against the simulator's vehicle, so Monte-Carlo statistics are flown by
the daemon's own phases and failsafe.
"""
