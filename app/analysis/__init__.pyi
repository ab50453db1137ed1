"""Linear analysis of the joint and its controllers: models, identification, stability, tuning.

Everything takes a `drivers.params.JointParams` and returns frozen pydantic models that
serialise to plain JSON (complex numbers as [re, im] pairs). The torque loop alone is
app.analysis.torque, the whole verdict and the one way to run it app.analysis.summary (both
imported by name: they use app.experiments and app.control, which use this package). Each name
loads its module on first use: a run's metrics take the inflection tangent without scipy (0.3 s).
"""

from .linear import (
    Controllability,
    Identification,
    InflectionTangent,
    StepResponse,
    controllability_class,
    identify,
    inflection_tangent,
    joint_step_response,
    joint_tf,
    pcu_tf,
)
from .sampled import SAMPLED_LAWS, SampledLoop, SampledStability, sampled_loop, sampled_stability
from .stability import (
    CascadeStability,
    PidStability,
    UltimateGain,
    cascade_closed_loop,
    cascade_stability,
    damping_min,
    hurwitz_matrix,
    hurwitz_minors,
    pid_loop,
    pid_stability,
    pid_tf,
    plant_tf,
    sorted_pairs,
    ultimate_gain_linear,
)
from .tuning import (
    CRITERIA,
    FORMS,
    Criterion,
    Form,
    Gains,
    RuleGains,
    all_rules,
    chien_hrones_reswick,
    ziegler_nichols,
)

__all__ = [
    "CRITERIA",
    "FORMS",
    "SAMPLED_LAWS",
    "CascadeStability",
    "Controllability",
    "Criterion",
    "Form",
    "Gains",
    "Identification",
    "InflectionTangent",
    "PidStability",
    "RuleGains",
    "SampledLoop",
    "SampledStability",
    "StepResponse",
    "UltimateGain",
    "all_rules",
    "cascade_closed_loop",
    "cascade_stability",
    "chien_hrones_reswick",
    "controllability_class",
    "damping_min",
    "hurwitz_matrix",
    "hurwitz_minors",
    "identify",
    "inflection_tangent",
    "joint_step_response",
    "joint_tf",
    "pcu_tf",
    "pid_loop",
    "pid_stability",
    "pid_tf",
    "plant_tf",
    "sampled_loop",
    "sampled_stability",
    "sorted_pairs",
    "ultimate_gain_linear",
    "ziegler_nichols",
]
