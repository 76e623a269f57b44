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

from ._calibrate import CalibrationCase as CalibrationCase
from ._calibrate import CalibrationResult as CalibrationResult
from ._calibrate import calibrate as calibrate
from ._calibrate import load_targets as load_targets
from ._cycles import Cycle as Cycle
from ._cycles import CycleBranch as CycleBranch
from ._cycles import continue_cycles as continue_cycles
from ._cycles import cycle_amplitude as cycle_amplitude
from ._cycles import find_cycle as find_cycle
from ._errors import ArgumentError as ArgumentError
from ._errors import ParameterError as ParameterError
from ._errors import ShimmyError as ShimmyError
from ._errors import SolverFailure as SolverFailure
from ._gradients import AmplitudeGradients as AmplitudeGradients
from ._gradients import AmplitudeSettings as AmplitudeSettings
from ._gradients import amplitude as amplitude
from ._gradients import amplitude_gradients as amplitude_gradients
from ._metrics import smooth_amplitude as smooth_amplitude
from ._metrics import steady_amplitude as steady_amplitude
from ._optimise import RobustResult as RobustResult
from ._optimise import TuneResult as TuneResult
from ._optimise import robust_minimise as robust_minimise
from ._optimise import tune_damper as tune_damper
from ._params import G_STANDARD as G_STANDARD
from ._params import Parameters as Parameters
from ._params import ParamInfo as ParamInfo
from ._presets import preset as preset
from ._risk import RiskResult as RiskResult
from ._risk import RiskTuneResult as RiskTuneResult
from ._risk import risk as risk
from ._risk import sobol_first_order as sobol_first_order
from ._risk import tune_damper_risk as tune_damper_risk
from ._risk import wilson_interval as wilson_interval
from ._rollout import PeakGradient as PeakGradient
from ._rollout import RolloutResult as RolloutResult
from ._rollout import RolloutTuneResult as RolloutTuneResult
from ._rollout import frozen_band as frozen_band
from ._rollout import peak_gradient as peak_gradient
from ._rollout import rollout as rollout
from ._rollout import tune_damper_rollout as tune_damper_rollout
from ._runway import FlatRunway as FlatRunway
from ._runway import HarmonicRunway as HarmonicRunway
from ._runway import MeasuredRunway as MeasuredRunway
from ._runway import RoughRunway as RoughRunway
from ._runway import Runway as Runway
from ._runway import roughness_psd as roughness_psd
from ._simulate import STATUS_NAMES as STATUS_NAMES
from ._simulate import SimulationResult as SimulationResult
from ._simulate import SolveOutput as SolveOutput
from ._simulate import simulate as simulate
from ._simulate import solve as solve
from ._speed import LinearSpeed as LinearSpeed
from ._speed import SpeedProfile as SpeedProfile
from ._speed import TabulatedSpeed as TabulatedSpeed
from ._speed import constant_speed as constant_speed
from ._speed import linear_speed as linear_speed
from ._stability import CriticalSpeeds as CriticalSpeeds
from ._stability import Modes as Modes
from ._stability import StabilityMap as StabilityMap
from ._stability import StabilityReport as StabilityReport
from ._stability import critical_speed_sensitivities as critical_speed_sensitivities
from ._stability import critical_speeds as critical_speeds
from ._stability import freeplay_linearisations as freeplay_linearisations
from ._stability import hopf_curve as hopf_curve
from ._stability import linearise as linearise
from ._stability import modes as modes
from ._stability import root_locus as root_locus
from ._stability import spectral_abscissa as spectral_abscissa
from ._stability import stability_map as stability_map
from ._stability import straight_running as straight_running
from ._sweep import STRATEGIES as STRATEGIES
from ._sweep import SweepResult as SweepResult
from ._sweep import sweep as sweep
from ._uncertain import Uncertain as Uncertain
from ._uncertain import parse_uncertain as parse_uncertain
from .models import MODELS as MODELS
from .models import NLG5 as NLG5
from .models import GearModel as GearModel
from .models import NLG5Params as NLG5Params
from .models import Somieski as Somieski
from .models import SomieskiParams as SomieskiParams
from .models import Thota7 as Thota7
from .models import Thota7Params as Thota7Params
from .models import get_model as get_model

__version__ = "0.1.0"
