"""Tables, figures and the ``wnepo-report`` CLI from run folders: the paper's Table 3 and Figures 4–8 from a
sweep, and the learning curve of one run.

``wnepo-report MULTIRUN_DIR [MULTIRUN_DIR ...] [--out DIR]`` (or ``python -m wnepo.reporting``): every run
directory under ``MULTIRUN_DIR`` (a folder with ``results.json`` and ``.hydra/config.yaml``, as
``wnepo-train -m`` leaves them in ``multirun/DATE/TIME/ALGO_ENV_sSEED/``; several folders: all their runs in
one report) is read, runs are grouped by method (``algo``; ``ALGO+EXPERT``, e.g. ``gps+mpc`` labelled
"GPS (MPC expert)", for runs with another expert than the default, ``gps+mpc+uniform`` for an imitation
weighted otherwise than Eq. 25, :func:`~wnepo.reporting.methods.method_id`) and each quantity is given as
mean ± std over the seeds (sample std, n − 1; one seed shows no ±); a seed that appears twice in one method
gets a note.
The report folder (default ``MULTIRUN_DIR/report/``) holds:

* ``table3.md``, ``table3.csv``: distance (m), average steps for task completion (foot touchdowns), convergence
  episodes, fall rate and effort per method, each measured row beside the paper's values;
* ``fig8.png`` return against episodes; ``fig4.png`` controller return per iteration (``iterations.csv``);
  ``fig5.png`` imitation RMSE per epoch (``imitation.csv``); ``fig6.png`` the six joint torques and ``fig7.png``
  lateral offset, CoM height and forward speed over one walk of the best policy (``walk.csv``);
* ``walk.mp4`` (or ``.gif``): a copy of the best run's video where it has one (nothing here needs GL);
* ``summary.json``: everything computed; ``runs.csv``: every run found, with its status.

Definitions (the README's "Comparing the methods" repeats them):

* **Average steps for task completion**: foot touchdowns over the evaluated walk (``walk.csv``), both feet
  together. A foot is on the ground while its normal contact force is above
  :data:`~wnepo.reporting.measures.CONTACT_THRESHOLD_N`; a change of state counts only once it has lasted
  :data:`~wnepo.reporting.measures.DEBOUNCE_STEPS` control steps; a touchdown is a change from air to ground.
  The state before the first row is the first row's, so a foot that starts on the floor is not a touchdown.
  "Failure" where most trials fall (mean ``eval_fall_rate`` > 0.5).
* **Convergence episodes**: see :func:`~wnepo.reporting.measures.convergence_episode`.

Runs without ``results.json``, with a corrupt one, or without a readable ``curve.csv`` are listed in
``table3.md``, ``runs.csv`` and on stderr, naming the file, and left out of the statistics. Runs of several
environments give one report per environment in ``OUT/ENV/`` (or only ``--env NAME``'s in ``OUT``).

Modules: :mod:`~wnepo.reporting.measures` (touchdowns, smoothing, convergence of one run),
:mod:`~wnepo.reporting.methods` (the paper's methods, order, labels and Table 3), :mod:`~wnepo.reporting.runs`
(finding and reading run folders), :mod:`~wnepo.reporting.stats` (mean ± std over seeds, one method's row, the
best run), :mod:`~wnepo.reporting.tables` (``table3.md``/``.csv``, ``runs.csv``), :mod:`~wnepo.reporting.figures`
(every figure, :func:`~wnepo.reporting.figures.save_figure`) and :mod:`~wnepo.reporting.cli` (the command).
"""

from wnepo.reporting.cli import ReportError, build_reports, main, write_report
from wnepo.reporting.figures import plot_learning_curve, save_figure
from wnepo.reporting.measures import (
    CONTACT_THRESHOLD_N,
    DEBOUNCE_STEPS,
    Convergence,
    Touchdowns,
    convergence_episode,
    count_touchdowns,
    moving_mean,
    smoothing_window,
    walk_touchdowns,
)
from wnepo.reporting.methods import PAPER_ORDER, PAPER_TABLE3, label, method_id, method_order
from wnepo.reporting.runs import Run, find_run_dirs, load_run, read_csv_rows
from wnepo.reporting.stats import MethodSummary, Stat, best_run, summarize_method

__all__ = [
    "CONTACT_THRESHOLD_N", "DEBOUNCE_STEPS", "PAPER_ORDER", "PAPER_TABLE3", "Convergence", "MethodSummary",
    "ReportError", "Run", "Stat", "Touchdowns", "best_run", "build_reports", "convergence_episode",
    "count_touchdowns", "find_run_dirs", "label", "load_run", "main", "method_id", "method_order", "moving_mean",
    "plot_learning_curve", "read_csv_rows", "save_figure", "smoothing_window", "summarize_method",
    "walk_touchdowns", "write_report",
]
