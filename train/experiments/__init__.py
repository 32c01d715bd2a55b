"""The paper's Tables I-III (Merzic et al. 2019, Sec. V) with our numbers beside theirs.

`paper` (the paper's numbers and columns), `cells` (cells, their intervals, verdicts), `stats` (the paired tests
and bootstrap intervals), `ct` (the two CT columns), `runner` (trainings through train.driver, evaluation),
`report` (Markdown / CSV / plots / JSON), `merge` (one table from several runs); the command is `cli`
(``python -m train.experiments``). The settings are one `train.config.ExperimentConfig`. docs/training.md,
"Experiments", describes the protocol.
"""

from train.config import FULL, QUICK, ExperimentConfig
from train.experiments.cells import Cell, cell_from_dict, compare, learned_cell, p_cell, verdicts, wilson
from train.experiments.ct import PAPER_CT_ACTION
from train.experiments.merge import merge
from train.experiments.paper import (BASELINE_COLUMNS, GAIN_CLAIM, LEARNED, PAPER, TEST_NOISE, TITLES, columns,
                                     pair_layout, paper_value, partner)
from train.experiments.report import csv_text, markdown, plot, plot_curves, print_summary, write_table
from train.experiments.runner import Runner, plateaued
from train.experiments.stats import (bootstrap_difference, bootstrap_gap, bootstrap_mean, compare_paired, mcnemar,
                                     paired_t, t_gap, t_mean)

__all__ = ["BASELINE_COLUMNS", "FULL", "GAIN_CLAIM", "LEARNED", "PAPER", "PAPER_CT_ACTION", "QUICK", "TEST_NOISE",
           "TITLES", "Cell", "ExperimentConfig", "Runner", "bootstrap_difference", "bootstrap_gap", "bootstrap_mean",
           "cell_from_dict", "columns", "compare", "compare_paired", "csv_text", "learned_cell", "markdown", "mcnemar", "merge", "paired_t",
           "p_cell", "pair_layout", "paper_value", "partner", "plateaued", "plot", "plot_curves", "print_summary",
           "t_gap", "t_mean", "verdicts", "wilson", "write_table"]
