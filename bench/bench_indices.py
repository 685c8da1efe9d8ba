"""
Benchmark of the index recursions: before and after, and against a per-sensor Python loop.

One step advances Sigma, Sigma^f and Sigma^t (priors and posteriors, plus R^ts and the
Sigma~^t of Proposition 1) of every sensor. Timed, in steps/s (one step = all sensors):

- after: core.indices.index_recursion (the recursion; R^ts and Sigma~^t for all steps at
  once, included in the time), and core.indices.index_step called once per step (what the
  monitor does);
- before: the previous batched index_step (`before_step` below, kept verbatim: einsum
  priors, four batched inverses per step), stepped the same way;
- the per-sensor loop: the same arithmetic sensor by sensor, one numpy call per (n, n)
  operation, as a straightforward implementation would.

All are checked to agree (to 1e-9 relative) before anything is timed. On a shared machine
the best of several runs is the figure least disturbed by other load.

Random scenarios: n = 4, a random connected graph (a random tree plus extra links), Metropolis
weights, random positive definite Q, Q^u, P0, R_i, R^u_i, and 1 or 2 measurements per sensor.
Run from the repository root (no network is used)::

    PYTHONPATH=. .venv/bin/python bench/bench_indices.py [--repeats 7] [--seed 1]
"""

import argparse
import time

from cmdf_ros.core.indices import index_recursion, index_step, phi_terms
from cmdf_ros.core.linalg import sym
from cmdf_ros.core.scenario import parse_scenario
import numpy as np

STATE_SIZE = 4
SIZES = (5, 100)


def random_pd(rng, size, scale=1.0):
    """Return a random symmetric positive definite matrix with eigenvalues >= scale / 2."""
    A = rng.standard_normal((size, size))
    return scale * (A @ A.T / size + 0.5 * np.eye(size))


def random_edges(rng, N, extra_degree=1.0):
    """Return the edges of a random connected graph: a random tree plus random extra links."""
    edges = {(int(rng.integers(0, i)) + 1, i + 1) for i in range(1, N)}
    # Extra links, about extra_degree per sensor, keep the degrees of the big case realistic.
    extra = int(extra_degree * N / 2)
    while extra > 0 and len(edges) < N * (N - 1) // 2:
        i, j = sorted(int(v) + 1 for v in rng.choice(N, size=2, replace=False))
        if (i, j) not in edges:
            edges.add((i, j))
            extra -= 1
    return sorted(edges)


def random_scenario(N, n=STATE_SIZE, seed=0):
    """Return a random, valid Scenario with N sensors and n states (Metropolis weights)."""
    rng = np.random.default_rng(seed)
    # A random rotation slightly outside the unit circle: the indices neither vanish nor blow up.
    Qr, _ = np.linalg.qr(rng.standard_normal((n, n)))
    F = 1.02 * Qr
    sensors = []
    for _ in range(N):
        m = int(rng.integers(1, 3))
        R = random_pd(rng, m)
        sensors.append({'H': rng.standard_normal((m, n)).tolist(), 'R': R.tolist(),
                        'R_nominal': (R * rng.uniform(0.5, 2.0) + 0.1 * np.eye(m)).tolist()})
    data = {
        'name': f'random-N{N}',
        'model': {'F': F.tolist(), 'Q': random_pd(rng, n, 0.1).tolist(),
                  'Q_nominal': random_pd(rng, n, 0.1).tolist()},
        'initial': {'x0': [0.0] * n, 'P0': random_pd(rng, n, 5.0).tolist()},
        'sensors': sensors,
        'topology': {'edges': [list(e) for e in random_edges(rng, N)], 'weights': 'metropolis'},
        'consensus_rounds': 3,
    }
    return parse_scenario(data, source='<bench>')


def _sym(A):
    return 0.5 * (A + A.T)


def loop_step(scenario, terms, sigma, sigma_f, sigma_t):
    """Do what index_step does, one sensor at a time with per-sensor numpy calls."""
    F, Q, Qu = scenario.F, scenario.Q, scenario.Q_nominal
    out = {key: np.empty_like(sigma) for key in
           ('sigma_prior', 'sigma', 'sigma_f_prior', 'sigma_f', 'sigma_t_prior', 'sigma_t',
            'gain_factor', 'r_ts', 'sigma_t_tilde')}
    for i in range(scenario.N):
        sp = _sym(F @ sigma[i] @ F.T + Q)
        sfp = _sym(F @ sigma_f[i] @ F.T + Qu)
        stp = _sym(F @ sigma_t[i] @ F.T + Q)
        s_post = _sym(np.linalg.inv(_sym(np.linalg.inv(sp)) + terms.phi[i]))
        sf_post = _sym(np.linalg.inv(_sym(np.linalg.inv(sfp)) + terms.phi_f[i]))
        G = sf_post @ np.linalg.inv(sfp)
        propagated = G @ stp @ G.T
        out['sigma_prior'][i] = sp
        out['sigma'][i] = s_post
        out['sigma_f_prior'][i] = sfp
        out['sigma_f'][i] = sf_post
        out['sigma_t_prior'][i] = stp
        out['sigma_t'][i] = _sym(propagated + sf_post @ terms.phi_t[i] @ sf_post)
        out['gain_factor'][i] = G
        out['r_ts'][i] = _sym(sf_post @ terms.phi_ts[i] @ sf_post)
        out['sigma_t_tilde'][i] = _sym(propagated + sf_post @ terms.phi_tilde[i] @ sf_post)
    return out


def _inv(A):
    return sym(np.linalg.inv(A))


def _prior(F, P, Q):
    return sym(np.einsum('ab,ibc,dc->iad', F, P, F) + Q)


def before_step(scenario, terms, sigma, sigma_f, sigma_t):
    """Do what index_step did before this change (batched over sensors, four inverses)."""
    F = scenario.F
    sfp = _prior(F, sigma_f, scenario.Q_nominal)
    sf_post = _inv(_inv(sfp) + terms.phi_f)
    G = sf_post @ np.linalg.inv(sfp)
    sp = _prior(F, sigma, scenario.Q)
    stp = _prior(F, sigma_t, scenario.Q)
    s_post = _inv(_inv(sp) + terms.phi)
    propagated = G @ stp @ np.swapaxes(G, -1, -2)
    st_post = sym(propagated + sf_post @ terms.phi_t @ sf_post)
    r_ts = sym(sf_post @ terms.phi_ts @ sf_post)
    st_tilde = sym(propagated + sf_post @ terms.phi_tilde @ sf_post)
    return {'sigma_prior': sp, 'sigma': s_post, 'sigma_f_prior': sfp, 'sigma_f': sf_post,
            'sigma_t_prior': stp, 'sigma_t': st_post, 'gain_factor': G, 'r_ts': r_ts,
            'sigma_t_tilde': st_tilde}


def run(step, scenario, terms, steps):
    """Run `steps` steps of `step` from P0; return the last result."""
    N, n = scenario.N, scenario.n
    start = np.broadcast_to(scenario.P0, (N, n, n))
    sigma, sigma_f, sigma_t = start.copy(), start.copy(), start.copy()
    res = None
    for _ in range(steps):
        res = step(scenario, terms, sigma, sigma_f, sigma_t)
        sigma, sigma_f, sigma_t = res['sigma'], res['sigma_f'], res['sigma_t']
    return res


def check_agree(scenario, terms, steps=20):
    """Assert that every implementation gives the same numbers after `steps` steps."""
    slow = run(loop_step, scenario, terms, steps)
    rec = index_recursion(scenario, steps)
    for step in (index_step, before_step):
        fast = run(step, scenario, terms, steps)
        for key in slow:
            np.testing.assert_allclose(fast[key], slow[key], rtol=1e-9, atol=1e-12, err_msg=key)
    for key in slow:
        if key != 'gain_factor':
            np.testing.assert_allclose(getattr(rec, key)[-1], slow[key], rtol=1e-9,
                                       atol=1e-12, err_msg=key)


def recursion_rate(scenario, steps, repeats, extras):
    """Return the best steps/s of index_recursion (with R^ts and Sigma~^t if `extras`)."""
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        rec = index_recursion(scenario, steps)
        if extras:
            rec.r_ts, rec.sigma_t_tilde
        rates.append(steps / (time.perf_counter() - t0))
    return max(rates)


def steps_per_second(step, scenario, terms, steps, repeats):
    """Return the best over `repeats` runs of the steps per second of `step`."""
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        run(step, scenario, terms, steps)
        rates.append(steps / (time.perf_counter() - t0))
    return max(rates)


def main(argv=None):
    """Check, time and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0].strip())
    parser.add_argument('--repeats', type=int, default=7,
                        help='timed runs per case (the best counts)')
    parser.add_argument('--seed', type=int, default=1, help='seed of the random scenarios')
    args = parser.parse_args(argv)
    rows = []
    for N in SIZES:
        scenario = random_scenario(N, seed=args.seed + N)
        terms = phi_terms(scenario)
        check_agree(scenario, terms)
        # About 0.2 s per timed run for the slower implementations on this kind of machine.
        steps = max(10, 20000 // N)
        rec = recursion_rate(scenario, steps, args.repeats, False)
        full = recursion_rate(scenario, steps, args.repeats, True)
        step = steps_per_second(index_step, scenario, terms, steps, args.repeats)
        before = steps_per_second(before_step, scenario, terms, steps, args.repeats)
        slow = steps_per_second(loop_step, scenario, terms, max(5, steps // 10), args.repeats)
        rows.append((N, scenario.n, len(scenario.edges), before, rec, full, step, slow))
    print(f'index recursions (Sigma, Sigma^f, Sigma^t, priors and posteriors; R^ts, Sigma~^t '
          f'where said), steps/s, one step = all sensors; best of {args.repeats} runs')
    print(f'{"N":>4}  {"n":>2}  {"edges":>5}  {"before":>8}  {"after":>8}  '
          f'{"+R^ts,St~":>9}  {"index_step":>10}  {"per-sensor loop":>15}  {"after/before":>12}')
    for N, n, edges, before, rec, full, step, slow in rows:
        print(f'{N:>4}  {n:>2}  {edges:>5}  {before:>8.0f}  {rec:>8.0f}  {full:>9.0f}  '
              f'{step:>10.0f}  {slow:>15.0f}  {rec / before:>11.1f}x')
    print('before: the previous batched index_step (all quantities every step); after: '
          'core.indices.index_recursion (R^ts, Sigma~^t on first use: +R^ts,St~ includes them); '
          'index_step: one call per step, as the monitor does')


if __name__ == '__main__':
    main()
