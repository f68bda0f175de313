"""A protocol's time windows (baseline, inflating, hold, deflating, late), where the
diagnosis and the refit place a residual."""
from __future__ import annotations

import math

from .logs import R0_SECONDS

VALIDATION7_WINDOWS = (("baseline", 5.0, 34.0), ("inflating", 34.0, 40.0),
                       ("hold", 40.0, 48.0), ("deflating", 48.0, 54.0))
RAMP_WINDOW_S = 6.0


def windows_for(protocol) -> list:
    """[(name, t0, t1)], t1 = inf for ``late``. For validation7 its fixed windows;
    otherwise baseline [5, first command), then per command 'inflating'/'deflating' for
    6 s and 'hold' to the next command (numbered when repeated), and 'late'."""
    times = sorted({float(c[0]) for c in protocol.commands})
    if protocol.name == "validation7" and times == [34.0, 48.0]:
        return [*VALIDATION7_WINDOWS, ("late", 54.0, math.inf)]
    out = [("baseline", R0_SECONDS, times[0] if times else math.inf)]
    seen = {}
    for i, tc in enumerate(times):
        nxt = times[i + 1] if i + 1 < len(times) else math.inf
        up = any(c[2] >= 0.5 for c in protocol.commands if float(c[0]) == tc)
        nm = "inflating" if up else "deflating"
        seen[nm] = seen.get(nm, 0) + 1
        sfx = "" if seen[nm] == 1 else str(seen[nm])
        out.append((nm + sfx, tc, min(tc + RAMP_WINDOW_S, nxt)))
        if i + 1 < len(times) and tc + RAMP_WINDOW_S < nxt:
            out.append(("hold" + sfx, tc + RAMP_WINDOW_S, nxt))
    last = times[-1] + RAMP_WINDOW_S if times else R0_SECONDS
    out.append(("late", last, math.inf))
    return out
