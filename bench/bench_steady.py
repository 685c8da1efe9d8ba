"""
Benchmark of the steady states and trace bounds: core.steady.steady_state before and after.

Before (`before_steady_state` below, the previous code kept for comparison): per sensor,
scipy's solve_discrete_are twice and solve_discrete_lyapunov twice, and the Delta R term of
the trace bound from the big block matrix (np.block of N^2 blocks per sensor, 93% of the
time at N = 100). After: core.steady.steady_state, all sensors at once (core.riccati:
doubling for the DARE, one batched Kronecker solve for the Lyapunov equations) and the
Frobenius norm of the block matrix as ||Lam^(1/2) V^T S V Lam^(1/2)||_F of the n x n
B = sum_j c_j^2 H_j^T (R^u_j)^-2 H_j, without forming it. Both are checked to agree first.

Random scenarios of bench/bench_indices.py (n = 4, Metropolis weights, 1 or 2 measurements
per sensor). Run from the repository root::

    PYTHONPATH=. .venv/bin/python bench/bench_steady.py [--repeats 3] [--L 20] [--sizes 5 100]
"""

import argparse
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from bench_indices import random_scenario  # noqa: E402
from cmdf_ros.core.indices import phi_terms, sensor_terms  # noqa: E402
from cmdf_ros.core.linalg import sym  # noqa: E402
from cmdf_ros.core.riccati import scipy_information_dare  # noqa: E402
from cmdf_ros.core.steady import steady_state  # noqa: E402
import numpy as np  # noqa: E402
from scipy import linalg  # noqa: E402

KEYS = ('sigma_prior', 'sigma', 'sigma_f_prior', 'sigma_f', 'sigma_t_prior', 'sigma_t', 'P',
        'rho', 'rho_printed')


def _before_rho(scenario, i, NLi, lbari, A, sf, P, dQ):
    """Return (corrected rho, printed rho) of sensor i as the previous code did (np.block)."""
    F = scenario.F
    fro = np.linalg.norm
    S = sf @ F.T @ P @ F @ sf
    S_printed = F @ sf @ P @ sf @ F.T
    active = [j for j in range(scenario.N) if NLi[j] != 0.0]
    G_L = [NLi[j] * np.linalg.solve(scenario.sensors[j].R_nominal, scenario.sensors[j].H)
           for j in active]
    G_0 = [np.linalg.solve(scenario.sensors[j].R_nominal, scenario.sensors[j].H) for j in active]
    dR_norm = np.sqrt(sum(fro(scenario.sensors[j].R_nominal - scenario.sensors[j].R) ** 2
                          for j in active))
    M_L = np.block([[a @ S @ b.T for b in G_L] for a in G_L])
    M_0 = np.block([[a @ S_printed @ b.T for b in G_0] for a in G_0])
    tail_q = fro(P) * fro(dQ)
    rho = (sum(abs(lbari[j]) * fro(S) * fro(A[j]) for j in active)
           + fro(M_L) * dR_norm + tail_q)
    rho_printed = (sum(lbari[j] * fro(S_printed) * fro(A[j]) for j in active)
                   + fro(M_0) * dR_norm + tail_q)
    return rho, rho_printed


def before_steady_state(scenario, L=None):
    """Return the previous steady_state's arrays as a dict (per-sensor scipy, np.block)."""
    terms = phi_terms(scenario, L)
    F, Q, Qu = scenario.F, scenario.Q, scenario.Q_nominal
    N, n = scenario.N, scenario.n
    out = {key: np.empty((N, n, n)) for key in KEYS[:7]}
    out['rho'], out['rho_printed'] = np.empty(N), np.empty(N)
    A, _, _, _ = sensor_terms(scenario)
    NL = N * terms.WL
    lbar = NL ** 2 - NL
    dQ = Qu - Q
    for i in range(N):
        sfp = scipy_information_dare(F, Qu, terms.phi_f[i])
        sf = sym(np.linalg.inv(np.linalg.inv(sfp) + terms.phi_f[i]))
        G = sf @ np.linalg.inv(sfp)
        Fb = F @ G
        P = sym(linalg.solve_discrete_lyapunov(Fb.T, np.eye(n)))
        sp = scipy_information_dare(F, Q, terms.phi[i])
        stp = sym(linalg.solve_discrete_lyapunov(Fb, F @ sf @ terms.phi_t[i] @ sf @ F.T + Q))
        out['sigma_f_prior'][i], out['sigma_f'][i], out['P'][i] = sfp, sf, P
        out['sigma_prior'][i] = sp
        out['sigma'][i] = sym(np.linalg.inv(np.linalg.inv(sp) + terms.phi[i]))
        out['sigma_t_prior'][i] = stp
        out['sigma_t'][i] = sym(G @ stp @ G.T + sf @ terms.phi_t[i] @ sf)
        out['rho'][i], out['rho_printed'][i] = _before_rho(scenario, i, NL[i], lbar[i], A, sf,
                                                           P, dQ)
    return out


def seconds(fn, repeats):
    """Return the median wall time of fn() over `repeats` runs."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main(argv=None):
    """Check, time and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0].strip())
    parser.add_argument('--repeats', type=int, default=3, help='timed runs per case (median)')
    parser.add_argument('--L', type=int, default=20, help='consensus rounds (default 20)')
    parser.add_argument('--sizes', type=int, nargs='+', default=[5, 100], help='values of N')
    parser.add_argument('--seed', type=int, default=1, help='seed of the random scenarios')
    args = parser.parse_args(argv)
    print(f'steady states and trace bounds of every sensor, n = 4, L = {args.L}; seconds, '
          f'median of {args.repeats} runs (before: once)')
    print(f'{"N":>4}  {"before s":>9}  {"after s":>8}  {"speed-up":>8}  {"max rel. diff":>13}')
    for N in args.sizes:
        scenario = random_scenario(N, seed=args.seed + N).with_L(args.L)
        t0 = time.perf_counter()
        old = before_steady_state(scenario)
        before = time.perf_counter() - t0
        new = steady_state(scenario)
        diff = max(float(np.abs(getattr(new, k) - old[k]).max() / np.abs(old[k]).max())
                   for k in KEYS)
        assert diff < 1e-8, diff
        after = seconds(lambda: steady_state(scenario), args.repeats)
        print(f'{N:>4}  {before:>9.3f}  {after:>8.4f}  {before / after:>7.0f}x  {diff:>13.1e}')


if __name__ == '__main__':
    main()
