"""Fitting eye pose, IPD and frustum to 2D projections: problem, model, linear starts, solvers, results,
and the PROBLEM.json / RESULT.json formats.
"""

import sys as _sys
import types as _types

from ._fit import FitResult as FitResult
from ._fit import fit as fit
from ._fit import fit_arrays as fit_arrays
from ._fit import fit_batch as fit_batch
from ._figures import report_figures as report_figures
from ._formats import problem_from_dict as problem_from_dict
from ._formats import read_problem as read_problem
from ._params import fit_params as fit_params
from ._problem import FitModel as FitModel
from ._problem import FitProblem as FitProblem
from ._problem import FitStructure as FitStructure
from ._problem import make_problem as make_problem
from ._report import build_report as build_report
from ._report import markdown_report as markdown_report
from ._report import text_report as text_report
from ._result import result_to_dict as result_to_dict
from ._solvers import SOLVERS as SOLVERS
from ._pose import FastProjection as FastProjection
from ._pose import PoseFitResult as PoseFitResult
from ._pose import fit_pose_batch as fit_pose_batch
from ._pose import project_fast as project_fast


class _CallableModule(_types.ModuleType):
    """``camfit.fit`` is both this subpackage and the function ``camfit.fit.fit``: calling it calls ``fit``."""

    def __call__(self, *args, **kwargs):
        return fit(*args, **kwargs)


_sys.modules[__name__].__class__ = _CallableModule

# The public names are the ones imported above, one line each (the helpers stay in their private modules).
__all__ = [_n for _n in dict(globals()) if not _n.startswith("_")]
