"""
Capturing a chaotic coupled map lattice with distributed FPD
============================================================

Beyond the paper's §IV, which stays in the non-chaotic regime: a ring of 60 logistic maps at
``a = 3.9`` (spatiotemporal chaos), 30 subsystems of 2 nodes, each with one broadcast
actuator, designed by :class:`fpd_control.DistributedFPD` on the linearisation at ``z*``. The
nonlinear stochastic lattice starts near ``z*``, runs uncontrolled for 40 steps (the unstable
fixed point dissolves into chaos), then the feedback is switched on. The script compares three
switch-on strategies over 40 seeded runs each and draws the deviation ``z - z*`` of one run
captured by the saturated feedback.

Run it standalone with ``python examples/chaotic_lattice.py [--out DIR]``.
"""

import argparse
import os

import matplotlib.pyplot as plt
import numpy as np

import fpd_control as fpd
from fpd_control.plotting import plot_spacetime

parser = argparse.ArgumentParser(description="Capturing a chaotic lattice with distributed FPD")
parser.add_argument("--out", default="figures", help="folder for the figure")
args = parser.parse_args()

L, A_LOG, EPS, NOISE, GAMMA = 60, 3.9, 0.33, 1e-4, 0.1
T_ON, STEPS, RUNS = 40, 120, 40

# %%
# The distributed design on the linearisation
# -------------------------------------------

A = fpd.cml_jacobian(L, A_LOG, EPS, sparse=True)
dist = fpd.DistributedFPD.from_partition(
    A, NOISE, np.arange(L) // 2, B="broadcast", Gamma=GAMMA
).fit()  # blocks of 2, the defaults
print(
    f"DistributedFPD: {dist.n_iter_} rounds, converged {dist.converged_}, "
    f"spectral radius {dist.spectral_radius():.3f}"
)

# %%
# Three ways of switching the feedback on
# ---------------------------------------
# A linear feedback designed at ``z*`` is only right near ``z*``. Applied without limits to
# the chaotic lattice it pushes it further away; limiting ``|u|``, or switching each
# subsystem on only while its window is near ``z*``, lets the chaos bring the lattice close
# enough to be captured.

lat = fpd.coupled_map_lattice(L, A_LOG, EPS, noise_cov=NOISE, actuators=dist.input_matrix())
x0 = np.random.default_rng(1).uniform(-0.05, 0.05, (RUNS, L)).T  # one column per run
strategies = {
    "always on, unlimited": {},
    "always on, |u| <= 0.2": {"saturation": 0.2},
    "local capture r = 0.5, |u| <= 0.2": {
        "saturation": 0.2,
        "capture_radius": 0.5,
        "capture": "local",
    },
}
print(f"{'switch-on strategy':36s} captured  median capture time")
results = {}
for name, options in strategies.items():
    sim = fpd.simulate_lattice(lat, dist, x0, STEPS, rng=2, n_runs=RUNS, t_on=T_ON, **options)
    results[name] = sim
    ok = sim.captured(tol=0.2)
    settle = sim.settling_time(0.2)[ok] - T_ON
    median = f"{np.median(settle):.0f} steps" if settle.size else "—"
    print(f"{name:36s} {ok.mean():7.0%}  {median}")

# %%
# One captured run
# ----------------
# The deviation ``z - z*`` on a symmetric-logarithmic colour scale centred at zero, so that
# both the chaos (``|z - z*|`` up to about 0.7) and the controlled residual (a few hundredths)
# are visible. What to look at: left of the dashed line the uncontrolled ring is chaotic
# (dark red and blue stripes, deviations of tenths); from the switch-on at ``t = 40`` the
# saturated distributed controllers bring every site, within a few steps, to the pale
# speckle of the noise (a few hundredths), and it stays there.

sim = results["always on, |u| <= 0.2"]
fig, ax = plt.subplots(figsize=(9, 4.5), layout="constrained")
plot_spacetime(
    sim.x[0],
    ax=ax,
    t_on=T_ON,
    norm="symlog",
    label="deviation $z - z^*$",
    title=f"a = {A_LOG}, eps = {EPS}, L = {L}: chaos, then distributed FPD "
    f"(|u| <= 0.2) from t = {T_ON}",
)
os.makedirs(args.out, exist_ok=True)
path = os.path.join(args.out, "chaotic_lattice_spacetime.png")
fig.savefig(path, dpi=150)
print(f"wrote {path}")
