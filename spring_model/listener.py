"""The listener of a protocol: the module it drives, the sensor facing it, and Eq. (1)'s two
parts of the listener's sensors over a logged run."""
from __future__ import annotations

import numpy as np

from .errors import InputError
from .params import COMPRESSIONS, WEIGHTINGS
from .sensors import sensor_parts


def active_and_facing(protocol, net):
    """The active module (that of the first command) and the listener's sensor facing it."""
    if not protocol.commands:
        raise InputError(f"protocol {protocol.name}: no commands; expected an active module")
    active = int(protocol.commands[0][1])
    nb = net.neighbour[protocol.listener]
    hit = np.flatnonzero(nb == active)
    if active < 0 or not len(hit):
        raise InputError(f"protocol {protocol.name}: active module {active} does not touch the "
                         f"listener {protocol.listener}; expected a neighbour")
    return active, int(hit[0])


def listener_parts(net, log, params, listener):
    """Eq. (1)'s two parts of the listener's sensors over the run, every reading in one pass:
    ({weighting: |stretch| (T, 6)}, {compression: compression part at A = 1 (T, 6)});
    output = |stretch| + A x part (sensors.sensor_parts)."""
    st = {w: [] for w in WEIGHTINGS}
    cp = {c: [] for c in COMPRESSIONS}
    for x, lv in zip(log.x, log.levels):
        s_, c_ = sensor_parts(x, net, lv, params)
        for w in WEIGHTINGS:
            st[w].append(s_[w][listener])
        for c in COMPRESSIONS:
            cp[c].append(c_[c][listener])
    return ({w: np.array(v) for w, v in st.items()}, {c: np.array(v) for c, v in cp.items()})
