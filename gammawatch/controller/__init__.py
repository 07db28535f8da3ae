"""Per-drone controllers: the prioritised CBF-QP (eq. 17), its task rows, and the baselines."""

from .baselines import gradient, santos_row
from .qp import CbfQp, QpInputs, QpParams, QpSolution, TaskRow
from .tasks import search_row, surveillance_row, team_share

__all__ = [
    "CbfQp", "QpInputs", "QpParams", "QpSolution", "TaskRow",
    "gradient", "santos_row", "search_row", "surveillance_row", "team_share",
]
