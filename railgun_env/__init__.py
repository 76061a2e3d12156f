"""railgun_env: a POGEMA-exact grid MAPF / lifelong-MAPF world.

Grids, instances and scenario files, generators, BFS distance fields, the simulator with POGEMA's
collision systems and metrics, and the PettingZoo / Gymnasium environments built on it.
"""

import os as _os

if "NUMBA_THREADING_LAYER" not in _os.environ:
    # Our parallel kernels (BFS batches, push prices) may run in a process that then forks pool workers
    # (`railgun eval --workers`, DAgger rounds): GNU OpenMP, numba's usual layer on Linux, is not fork-safe and
    # the forked worker dies. "forksafe" picks TBB if installed, else numba's own workqueue. Set before any
    # parallel kernel runs; an explicit NUMBA_THREADING_LAYER wins.
    import numba as _numba

    _numba.config.THREADING_LAYER = "forksafe"

from .distance import (
    UNREACHABLE,
    DistanceBudgetError,
    DistanceStore,
    component_labels,
    distance_field,
    distance_fields,
    distance_store,
)
from .grid import ACTION_NAMES, MOVES, NUM_ACTIONS, Grid, MapError, load_map, parse_movingai_map, parse_pogema_map
from .instance import (
    Instance,
    InstanceError,
    iter_pogema_instances,
    load_maps,
    load_pogema_instances,
    read_scen,
    write_pogema_instances,
    write_scen,
)
from .simulator import (
    COLLISION_SYSTEMS,
    ON_TARGET_MODES,
    ActionError,
    ConflictError,
    Simulator,
    StepResult,
    find_conflict,
    generate_goal_sequences,
    resolve_moves,
)

from .generators import (
    GRID_GENERATORS,
    GeneratorError,
    make_instance,
    maze_grid,
    puzzle_grid,
    random_grid,
    sample_starts_goals,
    warehouse_grid,
    warehouse_zones,
)
from .render import RenderError, agent_colors, gif_animation, render_ansi, render_rgb, svg_animation

__version__ = "0.1.0"

# ---------------------------------------------------------------- environments (Gymnasium registration on import)
from .envs import EnvConfigError, RailgunGymEnv, RailgunParallelEnv, parallel_env  # noqa: E402


def _register_gym_envs() -> None:
    import gymnasium
    from gymnasium.envs.registration import WrapperSpec

    sync = WrapperSpec("RailgunTimeLimitSync", "railgun_env.envs.gym_env:RailgunTimeLimitSync", {})
    for env_id, on_target in (("RailgunMAPF-v0", "nothing"), ("RailgunLMAPF-v0", "restart")):
        if env_id not in gymnasium.registry:
            gymnasium.register(env_id, entry_point="railgun_env.envs.gym_env:RailgunGymEnv",
                               kwargs={"on_target": on_target}, additional_wrappers=(sync,))


_register_gym_envs()

from .baselines import GreedyPolicy, RandomPolicy, run_episode  # noqa: E402
