"""camfit's numerics core, below ``fit``, ``calib`` and ``display``: the one Levenberg–Marquardt loop and its
stopping rule, the block normal equations with their damped Schur-complement solve, and the inverses of the
matrices they form."""

from ._engine import REASONS as REASONS
from ._engine import EngineResult as EngineResult
from ._engine import LoopResult as LoopResult
from ._engine import NormalEquations as NormalEquations
from ._engine import least_squares as least_squares
from ._engine import levenberg_marquardt as levenberg_marquardt
from ._engine import normal_equations as normal_equations
from ._engine import scaled_step as scaled_step
from ._engine import solve_damped as solve_damped
from ._engine import step_small as step_small
from ._inverse import arrow_inverse as arrow_inverse
from ._inverse import spd_inverse as spd_inverse
