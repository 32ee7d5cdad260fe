"""The classical planner: the non-learned reference every agent is compared with.

Shortest obstacle-free paths on a visibility graph over the inflated obstacles
(:mod:`~eahrl.planner.visibility`), the energy-optimal visiting order for the payloads with
station visits where the battery needs them (:mod:`~eahrl.planner.tour`, exact up to 8
targets), flown at the best-range cruise speed (:mod:`~eahrl.planner.cruise`) with a speed
profile that slows for turns (:mod:`~eahrl.planner.profile`) by a JAX path follower
(:mod:`~eahrl.planner.follower`).

    from eahrl.planner import plan_mission
    from eahrl.policies import PLANNER   # the planner as a Policy (built there, not here)
    policy_state = PLANNER.init(key, state, params)   # host: NumPy/SciPy planning
    action, policy_state = PLANNER.act(key, policy_state, state, params)   # jit/vmap-safe
    plan = plan_mission(state, params)   # waypoints, order, planned energy, for rendering
"""

from eahrl.planner.follower import MAX_WAYPOINTS, FollowerState, act
from eahrl.planner.plan import Plan, init, pack, plan_mission
from eahrl.planner.tour import STATION

__all__ = ["MAX_WAYPOINTS", "STATION", "FollowerState", "Plan", "act", "init", "pack",
           "plan_mission"]
