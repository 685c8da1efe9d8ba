"""
Benchmark: identification of the actual covariances and the truth-free consistency checks.

Prints figures, asserts nothing (docs/ANALYZE.md, `identify`, quotes them):

1. coverage and accuracy of core.identify: R seeded runs of K steps of seeded random
   systems (nominal covariances off by factors 0.3 to 4), the innovations of the exact CMDF
   (core.consistency.simulate_innovations, which the tests check against run_network); per
   weighting, how often the 95% intervals (batch means; and the model's asymptotic standard
   errors for comparison) cover the actual Q entries, R_i entries and Tr Sigma^t_i, and the
   relative errors; also the model's cov(b) against the spread of b over the runs;
2. core.consistency: the false-alarm rate with actual = nominal over many windows, and the
   fraction of runs in which R_j = 4 R^u_j (each sensor j) or Q = 4 Q^u is detected within
   200 steps, next to the share of R^u_j in sensor j's S (small shares cannot be detected).

    python bench/bench_identify.py [--runs 200] [--steps 5000] [--workers 2]
"""

import argparse
import os
import sys
import time

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')   # one BLAS thread per worker process
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..'))
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', 'test'))

from concurrent.futures import ProcessPoolExecutor  # noqa: E402

from cmdf_ros.core import consistency as cs  # noqa: E402
from cmdf_ros.core import identify as idf  # noqa: E402
from cmdf_ros.core import lti  # noqa: E402
from cmdf_ros.core.scenario import parse_scenario  # noqa: E402
from cmdf_ros.core.steady import steady_state  # noqa: E402
import numpy as np  # noqa: E402
import randsys as rs  # noqa: E402

SYSTEMS = [(1, 2, 4, 2), (2, 3, 3, 1)]
"""(seed, n, N, L) of the random systems (the first two of test_identify)."""


def system(seed, n, N, L, radius=0.9):
    """Return test_identify's random system: nominal covariances off by factors 0.3 to 4."""
    rng = np.random.default_rng(seed)
    edges = [[1, 2], [2, 3]] if N == 3 else None
    data = rs.random_system(rng, n=n, N=N, L=L, F=rs.random_F(rng, n, radius), edges=edges)

    def off(C):
        f = np.exp(rng.uniform(np.log(0.3), np.log(4.0), C.shape[0]))
        V = rs.random_orthogonal(rng, C.shape[0])
        S = rs.sqrtm_spd(C)
        return rs.sym(S @ V @ np.diag(f) @ V.T @ S).tolist()

    data['model']['Q_nominal'] = off(np.array(data['model']['Q']))
    for sen in data['sensors']:
        sen['R_nominal'] = off(np.array(sen['R']))
    return parse_scenario(data)


def one_run(task):
    """Identify one seeded run with both weightings; return what the summary needs."""
    spec, steps, r = task
    s = system(*spec)
    loop = lti.closed_loop(s)
    burn = idf.default_burn_in(s, loop)
    e, _ = cs.simulate_innovations(s, 1, burn + steps, np.random.default_rng(1000 + r))
    e = e[0, burn:]
    out = {'b': lti.vectorise(lti.sample_covariances(e, 10), lti.vector_index(loop.m, 10))}
    for w in idf.WEIGHTINGS:
        t0 = time.perf_counter()
        res = idf.identify_innovations(s, e, weighting=w, loop=loop)
        out[w] = {'time': time.perf_counter() - t0, 'theta': res.theta,
                  'ci': res.theta_ci95, 'se': res.theta_se_model, 'Q': res.Q, 'R': res.R,
                  'Q_ci': res.Q_ci95, 'R_ci': res.R_ci95, 'tr': np.trace(res.sigma_t,
                                                                         axis1=1, axis2=2),
                  'tr_ci': res.sigma_t_trace_ci95, 'constrained': res.constrained}
    return out


def covered(ci, truth, mask=None):
    """Return the fraction of entries of `truth` inside [ci[0], ci[1]] (optionally masked)."""
    inside = (ci[0] <= truth) & (truth <= ci[1])
    return inside[mask] if mask is not None else inside.ravel()


def identification(spec, runs, steps, workers):
    """Print coverage and accuracy of one system."""
    s = system(*spec)
    loop = lti.closed_loop(s)
    par = idf.Parametrisation.of(s)
    truth_theta = par.theta(s.Q, [sen.R for sen in s.sensors])
    truth_tr = np.trace(steady_state(s).sigma_t, axis1=1, axis2=2)
    t0 = time.perf_counter()
    with ProcessPoolExecutor(workers) as pool:
        results = list(pool.map(one_run, [(spec, steps, r) for r in range(runs)], chunksize=4))
    wall = time.perf_counter() - t0
    print(f'system seed={spec[0]} n={s.n} N={s.N} L={s.L} m={loop.m}: {runs} runs of {steps} '
          f'steps, {len(truth_theta)} parameters ({wall:.0f} s on {workers} workers)')
    upper = np.triu(np.ones((s.n, s.n), dtype=bool))
    for w in idf.WEIGHTINGS:
        rows = [res[w] for res in results]
        th = np.array([r['theta'] for r in rows])
        cov_theta = np.mean([covered(r['ci'].T, truth_theta) for r in rows])
        cov_model = np.mean([np.abs(r['theta'] - truth_theta) <= 1.96 * r['se'] for r in rows])
        cov_Q = np.mean([covered(r['Q_ci'], s.Q, upper) for r in rows])
        cov_R = [np.mean([covered(r['R_ci'][i], sen.R, np.triu(np.ones((sen.m, sen.m), bool)))
                          for r in rows]) for i, sen in enumerate(s.sensors)]
        cov_tr = np.mean([covered(r['tr_ci'].T, truth_tr) for r in rows], axis=0)
        err_Q = np.array([np.linalg.norm(r['Q'] - s.Q) / np.linalg.norm(s.Q) for r in rows])
        err_R = np.array([[np.linalg.norm(q - sen.R) / np.linalg.norm(sen.R)
                           for q, sen in zip(r['R'], s.sensors)] for r in rows])
        err_tr = np.abs(np.array([r['tr'] for r in rows]) / truth_tr - 1)
        print(f'  {w:10s}  {np.mean([r["time"] for r in rows]):.2f} s per run, '
              f'{np.mean([r["constrained"] for r in rows]):.0%} constrained')
        print(f'    coverage of the 95% intervals: theta {cov_theta:.3f} (model se '
              f'{cov_model:.3f}); Q entries {cov_Q:.3f}; R_i '
              + ' '.join(f'{c:.3f}' for c in cov_R) + '; Tr Sigma^t_i '
              + ' '.join(f'{c:.3f}' for c in cov_tr))
        print(f'    relative error Q: mean {err_Q.mean():.3f}, 95th pct '
              f'{np.percentile(err_Q, 95):.3f}; R_i mean '
              + ' '.join(f'{v:.3f}' for v in err_R.mean(axis=0))
              + f' (worst 95th pct {np.percentile(err_R, 95, axis=0).max():.3f})')
        print(f'    |Tr Sigma^t error|: mean {err_tr.mean():.4f}, per sensor '
              + ' '.join(f'{v:.4f}' for v in err_tr.mean(axis=0))
              + f', 95th pct {np.percentile(err_tr, 95):.4f}, max {err_tr.max():.4f}')
        z = (th.mean(axis=0) - truth_theta) / (th.std(axis=0) / np.sqrt(runs))
        print(f'    bias of theta in standard errors of the mean: max |z| = {np.abs(z).max():.1f}')
    b = np.array([res['b'] for res in results])
    S = lti.sample_vector_cov(loop, loop.omega(s.Q, [sen.R for sen in s.sensors]), 10, steps)
    ratio = b.var(axis=0) / np.diag(S)
    print(f'  model cov(b) vs the spread over runs: variance ratio median {np.median(ratio):.3f}'
          f', 5-95% {np.percentile(ratio, 5):.3f}-{np.percentile(ratio, 95):.3f} '
          f'({b.shape[1]} covariances)')


def feed(monitor, s, e, S):
    """Return the verdicts of one run (a fresh start)."""
    monitor.reset()
    offs = np.concatenate([[0], np.cumsum([sen.m for sen in s.sensors])])
    out = []
    for k in range(e.shape[0]):
        got = monitor.update(k + 1, {i + 1: e[k, offs[i]:offs[i + 1]] for i in range(s.N)},
                             {i + 1: S[i][k] for i in range(s.N)})
        out.extend(got.values())
    return out


def consistency(seed, n, N, L, windows):
    """Print the false-alarm rate and detection within 200 steps of one system."""
    base = system(seed, n, N, L)
    s = lti.with_covariances(base, base.Q_nominal, [sen.R_nominal for sen in base.sensors])
    monitor = cs.ConsistencyMonitor(s)
    runs = 20
    steps = monitor.burn_in + windows * monitor.window // (runs * N) + 1
    t0 = time.perf_counter()
    e, S = cs.simulate_innovations(s, runs, steps, np.random.default_rng(seed))
    verdicts = [v for r in range(runs) for v in feed(monitor, s, e[r], S)]
    kinds = {k: np.mean([v.finding == k for v in verdicts])
             for k in ('larger', 'smaller', 'correlated')}
    print(f'system seed={seed} n={n} N={N} L={L}, window {monitor.window}, burn-in '
          f'{monitor.burn_in}: false alarms {1 - np.mean([v.consistent for v in verdicts]):.4f}'
          f' over {len(verdicts)} sensor-windows (larger {kinds["larger"]:.4f}, smaller '
          f'{kinds["smaller"]:.4f}, correlated {kinds["correlated"]:.4f}; '
          f'{time.perf_counter() - t0:.0f} s)')
    ss = steady_state(s)
    runs = 200
    for j in list(range(N)) + [None]:
        if j is None:
            actual, what = lti.with_covariances(s, 4 * s.Q, [sen.R for sen in s.sensors]), 'Q'
        else:
            actual = lti.with_covariances(s, s.Q, [4 * sen.R if i == j else sen.R
                                                   for i, sen in enumerate(s.sensors)])
            what = f'R_{j + 1}'
        e, S = cs.simulate_innovations(actual, runs, 200, np.random.default_rng(seed + 1))
        own = every = 0
        for r in range(runs):
            verdicts = feed(monitor, s, e[r], S)
            flagged = {v.sensor for v in verdicts if not v.consistent}
            own += (j + 1 in flagged) if j is not None else 0
            every += len(flagged) == N
        if j is None:
            print(f'  Q = 4 Q^u: every sensor flags within 200 steps in {every / runs:.3f} '
                  'of the runs')
        else:
            sen = s.sensors[j]
            Sj = sen.H @ ss.sigma_f_prior[j] @ sen.H.T + sen.R_nominal
            share = np.trace(np.linalg.solve(Sj, sen.R_nominal)) / sen.m
            print(f'  {what} = 4 {what}^u (R^u share of S {share:.2f}): sensor {j + 1} flags '
                  f'within 200 steps in {own / runs:.3f} of the runs')


def main():
    """Run both parts and print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--runs', type=int, default=200)
    parser.add_argument('--steps', type=int, default=5000)
    parser.add_argument('--workers', type=int, default=2)
    parser.add_argument('--windows', type=int, default=20000)
    args = parser.parse_args()
    print('1. identification (95% intervals: batch means over 20 blocks)')
    for spec in SYSTEMS:
        identification(spec, args.runs, args.steps, args.workers)
    print('2. consistency (windowed NIS and autocorrelation, alpha 0.04 + 0.01)')
    for seed, n, N, L in [(1, 2, 4, 2), (2, 3, 3, 1), (5, 3, 5, 1)]:
        consistency(seed, n, N, L, args.windows)


if __name__ == '__main__':
    main()
