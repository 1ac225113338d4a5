"""Generalising learned movements: new goals, switching, latent sampling, trajectory export.

Goal changing (sec. II-G), switching (eq. 23), sampling in latent space, and the export of joint
trajectories a controller can play.

Two layers:

- pure functions on a :class:`~vaedmp.models.base.MovementModel` and *normalised* torch tensors
  (:func:`eta_ramp`, :func:`switch_weights`, :func:`switch_movement`, :func:`change_goal`,
  :func:`sample_latent`) -- what tests and experiments use;
- thin wrappers on a :class:`~vaedmp.data.demos.Demonstrations` that validate user input (movement
  names, goal dimension and joint limits, switch windows) and map everything back to radians
  (:func:`generate_goal`, :func:`generate_switch`, :func:`generate_samples`), plus
  :func:`export_trajectories` (npz or csv, written atomically, nothing written on error).

Goal changing takes its options as one :class:`GoalOptions` and finds the latent goal in one of
three ways (``goal_mode``, :data:`GOAL_MODES`):

- ``"encode"``: z_goal = encode(x_goal), the paper's (sec. II-G);
- ``"invert"``: z_goal = argmin_z ||decode(z) - x_goal||^2 started at encode(x_goal)
  (:func:`invert_decoder`) -- for goals outside the demonstrations, where the encoder's mapping
  and the decoder's inverse part ways;
- ``"task"``: the goal is a Cartesian tool position and z_goal = argmin_z ||FK(decode(z)) - p||^2
  (+ a joint-limit penalty) (:func:`task_latent_goal`), for sources with forward kinematics
  (:data:`TASK_FK`: the KUKA KR5).

``settle=True`` extends a rollout past T until the latent velocity has died down
(:func:`cut_settled`), so the movement arrives at its latent goal.

Every validation error is a :class:`~vaedmp.errors.VaedmpError` raised before anything is written.

Modules: ``common`` (shared helpers, :class:`GeneratedMovement`), ``options`` (:class:`GoalOptions`
and its checks), ``goal_search`` (the goal modes), ``task_space`` (forward kinematics and joint
bounds), ``settle``, ``goal_change``, ``switching``, ``sampling``, ``export`` (files and
joint-limit checks).

Shapes: N demonstrations, T steps, D joints, Z latent dims, K basis functions.
"""

from vaedmp.generalize.common import (
    GeneratedMovement,
    LatentState,
    goal_array,
    latent_goal,
    latent_state,
    movement_index,
    require_dynamics,
)
from vaedmp.generalize.export import (
    EXPORT_SUFFIXES,
    check_export_path,
    check_output_path,
    export_trajectories,
    limit_violations,
    read_trajectories,
)
from vaedmp.generalize.goal_change import (
    TASK_STARTS,
    GoalChange,
    change_goal,
    change_goal_detailed,
    check_goal,
    generate_goal,
)
from vaedmp.generalize.goal_search import (
    LatentGoal,
    find_latent_goal,
    invert_decoder,
    optimise_latent,
    task_latent_goal,
)
from vaedmp.generalize.options import (
    GOAL_MODES,
    GoalMode,
    GoalOptions,
    TaskSpace,
    check_goal_mode,
    check_limit_weight,
    check_search,
)
from vaedmp.generalize.sampling import generate_samples, sample_latent
from vaedmp.generalize.settle import check_settle, cut_settled, settle_cap
from vaedmp.generalize.switching import (
    SWITCH_MODES,
    SwitchMode,
    check_switch_mode,
    check_switch_window,
    eta_ramp,
    generate_switch,
    switch_movement,
    switch_weights,
)
from vaedmp.generalize.task_space import (
    TASK_DIMS,
    TASK_FK,
    check_task_goal,
    has_task_space,
    limit_penalty,
    normalised_bounds,
    task_fk,
)

__all__ = [
    "EXPORT_SUFFIXES",
    "GOAL_MODES",
    "SWITCH_MODES",
    "TASK_DIMS",
    "TASK_FK",
    "TASK_STARTS",
    "GeneratedMovement",
    "GoalChange",
    "GoalMode",
    "GoalOptions",
    "LatentGoal",
    "LatentState",
    "SwitchMode",
    "TaskSpace",
    "change_goal",
    "change_goal_detailed",
    "check_export_path",
    "check_output_path",
    "check_goal",
    "check_goal_mode",
    "check_limit_weight",
    "check_search",
    "check_settle",
    "check_switch_mode",
    "check_switch_window",
    "check_task_goal",
    "cut_settled",
    "eta_ramp",
    "export_trajectories",
    "find_latent_goal",
    "goal_array",
    "generate_goal",
    "generate_samples",
    "generate_switch",
    "has_task_space",
    "invert_decoder",
    "latent_goal",
    "latent_state",
    "limit_penalty",
    "limit_violations",
    "movement_index",
    "normalised_bounds",
    "optimise_latent",
    "read_trajectories",
    "require_dynamics",
    "sample_latent",
    "settle_cap",
    "switch_movement",
    "switch_weights",
    "task_fk",
    "task_latent_goal",
]
