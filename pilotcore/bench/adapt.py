"""``pilot bench adapt``: residual TD3's levers side by side, from the paper's single-environment TD3 to the
configured one, each at the same budget of environment steps in this process.

Every row adds one lever to the row above (the first is the paper's table flown one environment at a time,
one gradient step per environment step, as the adapt stage trained before it had environments side by
side); the last row is ``params.yaml: adapt`` as configured. Per row: environment steps per second (training
and evaluations together), and what the kept actor flies: the evaluator's PQR-MSE and completion of TL + the
residual on the updated target at the demo trim.
"""

from __future__ import annotations

import dataclasses
import resource
import sys
from pathlib import Path
from typing import Any

from pilotcore import maneuvers
from pilotcore.aircraft.factory import make_aircraft
from pilotcore.evaluate.rollout import WindowPolicyController, fly_point
from pilotcore.learn import residual
from pilotcore.learn.bc import TorchPolicy
from pilotcore.learn.policy import CompositeLSTMPolicy, PolicyArchitecture
from pilotcore.learn.transfer import load_transferred
from pilotcore.learn.vecenv import ManeuverTrackingVecEnv
from pilotcore.maneuvers.reference import load_reference, reference_path

LEVERS: tuple[tuple[str, dict[str, Any]], ...] = (
    ("the paper's TD3 table (C_RL 0.1), one environment", {
        "n_envs": 1, "updates_per_step": 1.0, "critic_only_updates": 0, "residual_penalty": 0.0,
        "layer_norm_critic": False, "env.c_rl": 0.1, "env.integral_scale_rad": 0.0, "env.observation": "paper",
        "env.reward": "paper", "gamma": 0.99, "restart": "eval", "n_step": 1}),
    ("+ C_RL by the rule from the measured deviation", {"env.c_rl": None}),
    ("+ 8 environments side by side", {"n_envs": 8}),
    ("+ 0.25 gradient steps per environment step", {"updates_per_step": 0.25}),
    ("+ critic warm-up on TL-flown transitions", {"critic_only_updates": None}),
    ("+ residual penalty", {"residual_penalty": None}),
    ("+ LayerNorm critic", {"layer_norm_critic": True}),
    ("+ integrated rate errors observed", {"env.integral_scale_rad": 0.5}),
    ("+ whole episodes, the completion observation and reward (no integrated errors)", {
        "env.integral_scale_rad": 0.0, "restart": None, "env.observation": None, "env.reward": None, "gamma": None,
        "n_step": None}),
)
"""Each lever as the ``adapt`` fields it sets (``env.<name>`` for the environment's); None takes the configured
value (or the default when the configuration leaves the lever off)."""
_DEFAULTS = {"critic_only_updates": 2000, "residual_penalty": 0.3}


def lever_configs(config: residual.AdaptConfig, timesteps: int) -> list[tuple[str, residual.AdaptConfig]]:
    """The cumulative configurations of :data:`LEVERS`, then the configured one, all at ``timesteps``."""
    out: list[tuple[str, residual.AdaptConfig]] = []
    fields: dict[str, Any] = {}
    env: dict[str, Any] = {}
    for name, changes in LEVERS:
        for key, value in changes.items():
            if key.startswith("env."):
                env[key[len("env."):]] = value if value is not None else getattr(config.env, key[len("env."):])
            else:
                fields[key] = value if value is not None else (getattr(config, key) or _DEFAULTS[key])
        lever = residual.replace_env(dataclasses.replace(config, timesteps=timesteps, **fields), **env)
        out.append((name, lever))
    out.append(("params.yaml as configured", dataclasses.replace(config, timesteps=timesteps)))
    return out


def paper_size_policy(like: CompositeLSTMPolicy) -> TorchPolicy:
    """An untrained policy of the paper's size (PolicyArchitecture's defaults) with ``like``'s normalisation:
    what the paper profile's base policy costs per call, for timing only."""
    buffers = dict(like.named_buffers())
    model = CompositeLSTMPolicy(PolicyArchitecture(), buffers["feature_min"].numpy(), buffers["feature_span"].numpy())
    model.eval()
    return TorchPolicy(model)


def bench(project: Any, maneuver_id: str, tl_models: Path, references: Path, timesteps: int,
          paper_size_base: bool = False, only: int | None = None) -> dict[str, Any]:
    """Train every row of :func:`lever_configs` on ``maneuver_id`` and fly its kept actor; steps/s relative to
    the first row (the single-environment path)."""
    c_rl = residual.measured_c_rl(project.fleet, project.adapt, project.sweep.demo_vt_fps, project.sweep.demo_h_ft)
    config = residual.replace_env(project.adapt, c_rl=c_rl["c_rl"])
    maneuver = maneuvers.get(maneuver_id)
    reference = load_reference(reference_path(references, project.sweep.demo_trim, maneuver_id))
    point = (project.sweep.demo_vt_fps, project.sweep.demo_h_ft)
    model, _ = load_transferred(tl_models / maneuver_id)
    base = paper_size_policy(model) if paper_size_base else TorchPolicy(model)

    def plane() -> Any:
        return make_aircraft(config.aircraft, project.fleet)

    tl_alone = fly_point(plane(), WindowPolicyController(base, project.evaluate.sample_dt_s), reference, maneuver,
                         project.evaluate, point)
    rows = []
    for index, (name, lever) in enumerate(lever_configs(config, timesteps)):
        if only is not None and index not in (0, only):
            continue

        def score(actor: Any, lever: residual.AdaptConfig = lever) -> dict[str, Any]:
            run = fly_point(plane(), residual.ResidualController(base, actor, reference, lever.env), reference,
                            maneuver, project.evaluate, point)
            return {"pqr_mse": run.metrics["pqr_mse"], "completed": run.completed}

        def environments(n: int, seed: int, sync: int, lever: residual.AdaptConfig = lever) -> Any:
            return ManeuverTrackingVecEnv(plane, reference, [point], base, lever.env, n, seed, sync,
                                          criterion=maneuver.criterion)

        print(f"[bench adapt] {maneuver_id}: {name}", file=sys.stderr, flush=True)
        _, curves, seconds = residual.train(environments, lever, f"bench {maneuver_id} {index}", score=score)
        kept = max(curves["evaluations"], key=residual.rank_of(scored=True))
        rows.append({"lever": name, "n_envs": lever.n_envs, "updates_per_step": lever.updates_per_step,
                     "critic_only_updates": lever.critic_only_updates, "residual_penalty": lever.residual_penalty,
                     "layer_norm_critic": lever.layer_norm_critic,
                     "integral_scale_rad": lever.env.integral_scale_rad, "timesteps": timesteps, "seconds": seconds,
                     "steps_per_s": timesteps / seconds, "kept_actor_of_step": kept["timesteps"],
                     "pqr_mse": kept["pqr_mse"], "completed": kept["completed"]})
    for row in rows:
        row["speedup_vs_single_env"] = row["steps_per_s"] / rows[0]["steps_per_s"]
    return {"maneuver": maneuver_id, "aircraft": config.aircraft, "c_rl": c_rl["c_rl"],
            "deviation": c_rl["deviation"], "paper_size_base": paper_size_base,
            "tl_alone": {"pqr_mse": tl_alone.metrics["pqr_mse"], "completed": tl_alone.completed},
            "rows": rows, "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}
