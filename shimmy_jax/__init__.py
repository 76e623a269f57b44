"""shimmy_jax: a differentiable simulator of aircraft nose landing gear shimmy.

Importing the package switches JAX to float64 (`jax_enable_x64`): states,
parameters and time are float64 throughout, because stability margins and
gradients near a Hopf point need more than single precision. It also turns off
XLA:CPU's concurrency-optimised scheduler, which can deadlock batched eigen-analyses
(see `shimmy_jax._xla_flags`); import shimmy_jax before running any JAX computation.
"""

from . import _xla_flags

_xla_flags.apply()

import jax as _jax

_jax.config.update("jax_enable_x64", True)

from ._errors import ArgumentError as ArgumentError
from ._errors import ParameterError as ParameterError
from ._errors import ShimmyError as ShimmyError
from ._errors import SolverFailure as SolverFailure
from ._errors import SweepInterrupted as SweepInterrupted
from ._version import __version__ as __version__
from .analysis._continuation import CycleBranch as CycleBranch
from .analysis._continuation import continue_cycles as continue_cycles
from .analysis._critical import CriticalSpeeds as CriticalSpeeds
from .analysis._critical import critical_speeds as critical_speeds
from .analysis._cycle_gradients import cycle_amplitude as cycle_amplitude
from .analysis._freeplay import freeplay_linearisations as freeplay_linearisations
from .analysis._frozen_band import frozen_band as frozen_band
from .analysis._linearise import Modes as Modes
from .analysis._linearise import linearise as linearise
from .analysis._linearise import modes as modes
from .analysis._linearise import spectral_abscissa as spectral_abscissa
from .analysis._linearise import straight_running as straight_running
from .analysis._maps import RootLocus as RootLocus
from .analysis._maps import StabilityMap as StabilityMap
from .analysis._maps import hopf_curve as hopf_curve
from .analysis._maps import root_locus as root_locus
from .analysis._maps import stability_map as stability_map
from .analysis._sensitivity import critical_speed_sensitivities as critical_speed_sensitivities
from .analysis._shooting import Cycle as Cycle
from .analysis._shooting import find_cycle as find_cycle
from .analysis._stability_report import StabilityReport as StabilityReport
from .analysis.criticality._bautin import second_lyapunov as second_lyapunov
from .analysis.criticality._diagram import BifurcationDiagram as BifurcationDiagram
from .analysis.criticality._diagram import bifurcation_diagram as bifurcation_diagram
from .analysis.criticality._lyapunov import HopfPoint as HopfPoint
from .analysis.criticality._lyapunov import first_lyapunov as first_lyapunov
from .analysis.criticality._lyapunov import hopf_point as hopf_point
from .analysis.criticality._lyapunov import lyapunov_gradients as lyapunov_gradients
from .design._calibrate import CalibrationResult as CalibrationResult
from .design._calibrate import calibrate as calibrate
from .design._optimise import TuneResult as TuneResult
from .design._optimise import tune_damper as tune_damper
from .design._robust import RobustResult as RobustResult
from .design._robust import robust_minimise as robust_minimise
from .design._rollout_tuning import PeakGradient as PeakGradient
from .design._rollout_tuning import RolloutTuneResult as RolloutTuneResult
from .design._rollout_tuning import peak_gradient as peak_gradient
from .design._rollout_tuning import tune_damper_rollout as tune_damper_rollout
from .design._targets import CalibrationCase as CalibrationCase
from .design._targets import load_targets as load_targets
from .design._uncertain import Uncertain as Uncertain
from .design._uncertain import parse_uncertain as parse_uncertain
from .design.identification._identify import identify as identify
from .design.identification._records import Record as Record
from .design.identification._records import read_record as read_record
from .design.identification._result import Identification as Identification
from .design.risk._result import RiskResult as RiskResult
from .design.risk._risk import risk as risk
from .design.risk._stats import sobol_first_order as sobol_first_order
from .design.risk._stats import wilson_interval as wilson_interval
from .design.risk._tune import RiskTuneResult as RiskTuneResult
from .design.risk._tune import tune_damper_risk as tune_damper_risk
from .models import MODELS as MODELS
from .models import NLG5 as NLG5
from .models import GearModel as GearModel
from .models import NLG5Params as NLG5Params
from .models import Somieski as Somieski
from .models import SomieskiParams as SomieskiParams
from .models import Thota7 as Thota7
from .models import Thota7Params as Thota7Params
from .models import get_model as get_model
from .models._params import G_STANDARD as G_STANDARD
from .models._params import Parameters as Parameters
from .models._params import ParamInfo as ParamInfo
from .models._presets import preset as preset
from .models._runway import FlatRunway as FlatRunway
from .models._runway import HarmonicRunway as HarmonicRunway
from .models._runway import MeasuredRunway as MeasuredRunway
from .models._runway import RoughRunway as RoughRunway
from .models._runway import Runway as Runway
from .models._runway import roughness_psd as roughness_psd
from .simulation._gradients import AmplitudeGradients as AmplitudeGradients
from .simulation._gradients import amplitude as amplitude
from .simulation._gradients import amplitude_gradients as amplitude_gradients
from .simulation._metrics import smooth_amplitude as smooth_amplitude
from .simulation._metrics import steady_amplitude as steady_amplitude
from .simulation._settings import AmplitudeSettings as AmplitudeSettings
from .simulation._settings import RunSettings as RunSettings
from .simulation._simulate import SimulationResult as SimulationResult
from .simulation._simulate import simulate as simulate
from .simulation._solve import STATUS_NAMES as STATUS_NAMES
from .simulation._solve import SolveOutput as SolveOutput
from .simulation._solve import Status as Status
from .simulation._solve import solve as solve
from .simulation._speed import LinearSpeed as LinearSpeed
from .simulation._speed import SpeedProfile as SpeedProfile
from .simulation._speed import TabulatedSpeed as TabulatedSpeed
from .simulation._speed import constant_speed as constant_speed
from .simulation._speed import linear_speed as linear_speed
from .simulation.rollout._result import RolloutResult as RolloutResult
from .simulation.rollout._rollout import rollout as rollout
from .simulation.sweep._result import SweepResult as SweepResult
from .simulation.sweep._sweep import STRATEGIES as STRATEGIES
from .simulation.sweep._sweep import sweep as sweep
