"""
cmdf-analyze: offline analysis of a scenario, without ROS.

Subcommands (each prints a readable table, or with ``--json`` one JSON document on stdout):

    check SCENARIO            validate and summarise (graph, weights, observability, Assumption 4)
    indices SCENARIO          the three index recursions, Phi terms and relations per step
    sweep-L SCENARIO          one-step indices and Phi terms against L (the paper's Cases 1-4)
    steady SCENARIO           steady states and the trace bound (printed and corrected)
    montecarlo SCENARIO       empirical error covariance against Sigma^t and Sigma^f
    plot-k SCENARIO           traces of the indices against k with steady levels (Case 5)
    design SCENARIO           rounds, inflation and sensitivity from the steady states
    identify SCENARIO RECORD  the actual Q, R_i identified from a run's innovations (no truth)

Exit status: 0 success, 1 an output file could not be written, 2 a usage error or an invalid
scenario (one line on stderr, never a traceback), 3 no steady state (Assumption 4 fails).
The JSON layout is documented in docs/ANALYZE.md; sensor ids are 1-based, matrices are nested
lists, and every quantity is a posterior (k|k) unless its name ends in ``_prior``.

One module per subcommand (check, indices, sweep, steady, montecarlo, plot_k), each with
add_arguments(parser) and main(args); `cli` builds the parser and dispatches. The core modules
are imported inside the subcommands, so ``--help`` and argument errors do not pay for numpy,
scipy or matplotlib, and this package never imports rclpy.
"""

from .check import render_check, run_check
from .cli import build_parser, main
from .common import PROG
from .design import render_design, run_design
from .indices import render_indices, run_indices
from .montecarlo import ALPHA, render_montecarlo, run_montecarlo
from .plot_k import render_plot_k, run_plot_k
from .steady import EXIT_NOT_STABILISABLE, render_steady, run_steady
from .sweep import plot_sweep, render_sweep, run_sweep
from ..progress import Bar as _Progress

# Not plot_k.plot_k: the name is the subcommand's module.
__all__ = [
    'ALPHA', 'build_parser', 'EXIT_NOT_STABILISABLE', 'main', 'plot_sweep', 'PROG',
    'render_check', 'render_indices', 'render_montecarlo', 'render_plot_k', 'render_steady',
    'render_sweep', 'run_check', 'run_indices', 'run_montecarlo', 'run_plot_k', 'run_steady',
    'run_sweep', '_Progress',
]
__all__ += ['render_design', 'run_design']
