#!/usr/bin/env python3
"""Writes arrivals.trace: the arrival sequence of both links for scenario.toml.

SYNTHETIC, not a recording: a two-state (Gilbert-Elliott) chain per link, seeded, standing in
for the recorded sequence of the published double-integrator example, which is not available
here. Re-running this script rewrites the file byte for byte.
"""
import random

STEPS = 100
rng = random.Random(16)


def link():
    good, out = True, []
    for _ in range(STEPS):
        # P(good -> bad) = 0.1, P(bad -> good) = 0.4; arrival 0.95 in good, 0.2 in bad.
        good = (rng.random() >= 0.1) if good else (rng.random() < 0.4)
        out.append(1 if rng.random() < (0.95 if good else 0.2) else 0)
    return out


up, down = link(), link()
up[0] = down[0] = 1  # step 0 is the known initial condition
lines = [
    "# safeloop-trace v1",
    "# period: 1 s",
    "# links: uplink downlink",
    "# delays: no",
    f"# steps: {STEPS}",
    "# provenance: synthetic: examples/double-integrator/make_arrivals.py (Gilbert-Elliott per link, seed 16); a stand-in for the published example's recorded sequence, not a recording",
    "# SYNTHETIC arrival sequence: not a recording; see make_arrivals.py",
]
lines += [f"{k} {u} {d}" for k, (u, d) in enumerate(zip(up, down))]
with open("arrivals.trace", "w") as f:
    f.write("\n".join(lines) + "\n")
