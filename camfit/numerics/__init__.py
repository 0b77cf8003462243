"""camfit's numerics core, below ``fit``, ``calib`` and ``display``: the one Levenberg–Marquardt loop, its named
state and documented configuration, and its stopping rule (``_engine``); the block normal equations with their
damped Schur-complement solve and predicted decrease (``_schur``); the inverses of the matrices they form
and the covariance algebra on them (``_inverse``); the robust losses and their reweighting (``_robust``); and the planarity test of a point set
(``_planarity``). Each formula is written here once; fit, calib and display calibration call it."""

from ._engine import CONFIG as CONFIG
from ._engine import REASONS as REASONS
from ._engine import EngineResult as EngineResult
from ._engine import LMConfig as LMConfig
from ._engine import LoopResult as LoopResult
from ._engine import LoopState as LoopState
from ._engine import least_squares as least_squares
from ._engine import levenberg_marquardt as levenberg_marquardt
from ._engine import normal_equations as normal_equations
from ._engine import scaled_step as scaled_step
from ._engine import step_small as step_small
from ._inverse import ArrowInverse as ArrowInverse
from ._inverse import arrow_covariance as arrow_covariance
from ._inverse import arrow_inverse as arrow_inverse
from ._inverse import arrow_inverse_blocks as arrow_inverse_blocks
from ._inverse import NULL_RTOL as NULL_RTOL
from ._inverse import propagate_covariance as propagate_covariance
from ._inverse import rank_update as rank_update
from ._inverse import reduced_sensitivity as reduced_sensitivity
from ._inverse import scaled_covariance as scaled_covariance
from ._inverse import scaled_inverse as scaled_inverse
from ._inverse import spd_inverse as spd_inverse
from ._planarity import BOARD_PLANAR_RTOL as BOARD_PLANAR_RTOL
from ._planarity import COLLINEAR_RTOL as COLLINEAR_RTOL
from ._planarity import HOMOGRAPHY_START_RATIO as HOMOGRAPHY_START_RATIO
from ._planarity import NEAR_PLANAR as NEAR_PLANAR
from ._planarity import PLANAR_RTOL as PLANAR_RTOL
from ._planarity import planarity as planarity
from ._robust import LOSSES as LOSSES
from ._robust import irls_weights as irls_weights
from ._robust import robust_factor as robust_factor
from ._robust import robust_rho as robust_rho
from ._schur import NormalEquations as NormalEquations
from ._schur import block_solve as block_solve
from ._schur import marquardt_diagonal as marquardt_diagonal
from ._schur import model_decrease as model_decrease
from ._schur import predicted_decrease as predicted_decrease
from ._schur import schur_complement as schur_complement
from ._schur import solve_damped as solve_damped
from ._schur import solve_damped_small as solve_damped_small
