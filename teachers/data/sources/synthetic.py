"""Tiny hand-made scenarios for tests and examples (no files, no simulator)."""

from __future__ import annotations

import numpy as np

from teachers.data.formats.scenario import LaneMap, Scenario
from teachers.data.geometry import heading_unit_vector


def straight_road_scenario(
    scenario_id: str = "synthetic/0",
    num_agents: int = 3,
    num_steps: int = 55,
    history_steps: int = 20,
    future_steps: int = 30,
    speed_mps: float = 10.0,
    heading_rad: float = 0.0,
    origin_xy_m: tuple[float, float] = (100.0, -50.0),
    seed: int = 0,
) -> Scenario:
    """Agents driving straight along parallel lanes of a straight road at 10 Hz.

    Agent ``i`` drives in lane ``i`` (3.5 m apart) at ``speed_mps`` along ``heading_rad``; the
    focal agent is agent 0. Small seeded noise makes histories differ.

    Returns:
        A validated scenario with one 200 m lane per agent.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(num_steps) * 0.1
    direction = heading_unit_vector(heading_rad)
    normal = np.array([-direction[1], direction[0]])
    origin = np.asarray(origin_xy_m)
    xy = np.zeros((num_agents, num_steps, 2))
    for a in range(num_agents):
        along = (speed_mps + a) * t + 5.0 * a
        xy[a] = origin + along[:, None] * direction + 3.5 * a * normal
        xy[a] += rng.normal(scale=0.02, size=(num_steps, 2))
    # the generator's own velocity (as a simulator reports it): no step reads a later one
    vel = np.broadcast_to(((speed_mps + np.arange(num_agents)) [:, None, None]
                           * direction[None, None, :]),
                          (num_agents, num_steps, 2)).astype(np.float32)
    heading = np.full((num_agents, num_steps), heading_rad, np.float32)
    lines = [origin - 50 * direction + 3.5 * a * normal + np.linspace(0, 200, 11)[:, None] *
             direction for a in range(num_agents)]
    lane_ids = np.arange(10, 10 + num_agents, dtype=np.int64)
    lanes = LaneMap(
        lane_ids=lane_ids,
        source_lane_ids=[f"lane{a}" for a in range(num_agents)],
        centerlines_m=lines,
        successors=[np.zeros(0, np.int64) for _ in range(num_agents)],
        predecessors=[np.zeros(0, np.int64) for _ in range(num_agents)],
        left_neighbor=np.array([lane_ids[a + 1] if a + 1 < num_agents else -1
                                for a in range(num_agents)], np.int64),
        right_neighbor=np.array([lane_ids[a - 1] if a > 0 else -1 for a in range(num_agents)],
                                np.int64),
        is_intersection=np.zeros(num_agents, bool),
    )
    return Scenario(
        scenario_id=scenario_id, dataset="sumo", source_file="<synthetic>",
        source_ids={"seed": seed}, sample_rate_hz=10.0, history_steps=history_steps,
        future_steps=future_steps, track_ids=[f"veh{a}" for a in range(num_agents)],
        object_types=["vehicle"] * num_agents, xy_m=xy, heading_rad=heading,
        velocity_mps=vel, valid=np.ones((num_agents, num_steps), bool), focal_index=0,
        lanes=lanes,
    )
