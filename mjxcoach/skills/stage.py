"""`python train.py skills`: expert rollouts -> (s0, s_h) -> VQ-VAE -> 15 teachable skills.

Writes ``repels.npz`` (every rolled-out serve: s0, s_h, success, family, expert),
``regions.json`` (expert success per serve region), ``skills.json`` (the fields of
``mjxcoach.skills.library``), VQ-VAE checkpoints, figures (the dataset, codebook usage, one
instruction picture per skill as in the paper's Fig. 2 and a sheet with all of them) and a
report section. The experts rolled out are found by ``mjxcoach.skills.collect.find_experts`` (its
order is documented there); where none exists, the scripted arm striker stands in.
With ``--from-checkpoint`` it trains nothing: it copies the shipped
``mjxcoach/checkpoints/skills/`` (``skills.json``, ``regions.json``,
``figures/skills_sheet.png``) into the run directory, after checking that the library was
discovered on this run's table (``artifacts.MUST_MATCH``); the study stage of an ``all`` run
then reads that ``skills.json``.
"""

from __future__ import annotations

import logging
import pathlib
import shutil

import jax
import numpy as np

from mjxcoach import artifacts
from mjxcoach.io.figures import save_figure
from mjxcoach.rl import atacom
from mjxcoach.rl import population as population_lib
from mjxcoach.sim import AirHockeyEnv, analytic
from mjxcoach.sim import env as env_lib
from mjxcoach.skills import collect, discover, report, vqvae
from mjxcoach.skills.library import (
    FAMILIES,
    SkillLibrary,
    check_library_folder,
    reading_misses,
    save_json,
    skill_paths,
)

log = logging.getLogger(__name__)

SHIPPED = artifacts.shipped(artifacts.SKILLS_DIR)


def load_shipped(config, run, shipped: pathlib.Path = SHIPPED) -> SkillLibrary:
    """Copy the shipped skill library (``artifacts.LIBRARY_FILES``) into ``run``; -> the library.

    Refused, naming the folder or field, when a file is missing or the library was discovered
    on another table than this run's (``skills.library.check_library_folder``).
    """
    library = check_library_folder(config, shipped)
    for name, target in artifacts.LIBRARY_FILES.items():
        (run.path / target).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(shipped / name, run.path / target)
    return library


def run(config, run, options) -> str:
    if options.from_checkpoint:
        return _run_shipped(config, run)
    c = config.skills
    key = jax.random.PRNGKey(config.seed)
    k_serve, k_aim, k_roll, k_vq = jax.random.split(key, 4)
    source, repels, families = _collect(config, options, k_serve, k_aim, k_roll)
    np.savez(run.path / "repels.npz", **repels._asdict())
    regions = collect.success_by_region(repels, config.sim)
    run.write_json("regions.json", regions)
    success = np.asarray(repels.success)
    run.log(stage="collect", n_serves=len(success), success_rate=float(success.mean()))
    if not success.any():  # raised once repels.npz and regions.json are written
        raise discover.SkillDiscoveryError(
            f"the expert repelled none of the {len(success)} serves into the goal; train it "
            "longer (python train.py expert --preset paper) or use the shipped skill library "
            "(python train.py skills --from-checkpoint)")
    data = np.concatenate([repels.s0, repels.s_h], axis=1)[success]
    model, params, normalizer, history = vqvae.fit(c.vqvae, data, k_vq, run=run,
                                                   resume=options.resume)
    spec = analytic.table_spec(config.sim)
    library = discover.build_library(c, model, params, normalizer, repels, spec, families)
    codes = np.asarray(vqvae.assign(model, params, normalizer.normalize(data)))

    save_json(library, run.path / "skills.json", spec)
    figs = _figures(config, run, library, repels, codes, c.vqvae.num_codes)

    return report.trained(source, success, c.vqvae, history, codes, library, figs,
                          reading_misses(spec, library))


def _collect(config, options, k_serve, k_aim, k_roll):
    """Roll the experts (``collect.find_experts``; else the scripted arm striker) out over the
    serves -> (what was rolled out, in words; the repels on the host; the members' families)."""
    origin, members = collect.find_experts(config, options.inputs.get("expert"))
    if members is None:
        source = ("the scripted arm striker (no trained expert checkpoint yet), with a random "
                  "aim per serve: direct or banked off either side rim, 1.0-1.6 m/s")
    else:
        source = report.experts_origin(origin)
    log.info("[skills] rolling out %s", source)
    serves = collect.make_serves(config, k_serve)
    trained = config if members is None else population_lib.trained_config(members, config)
    env = AirHockeyEnv(trained.sim) if members is None else atacom.build_env(trained)
    one = jax.eval_shape(env.reset, jax.random.PRNGKey(0))  # traced, not allocated
    env_lib.check_batch(one, serves.shape[0], "skills.collect.n_serves", trained.sim)
    if members is None:
        aims = collect.random_aims(k_aim, serves.shape[0])
        repels = collect.make_collect(env, collect.scripted_expert(env))(serves, k_roll, aims)
        families = ()
    else:
        repels = collect.collect_population(env, members[0].network, members, serves, k_roll)
        families = tuple(m.family for m in members)
    return source, jax.device_get(repels), families


def _run_shipped(config, run) -> str:
    """--from-checkpoint: the shipped library instead of rollouts and VQ-VAE training."""
    library = load_shipped(config, run)
    where = f"{artifacts.shown(SHIPPED)}/"
    log.info("[skills] --from-checkpoint: using the shipped skill library %s (no rollouts, "
             "no VQ-VAE training)", where)
    run.log(stage="skills", source="shipped", checkpoint=str(SHIPPED),
            num_skills=library.num_skills)
    spec = analytic.table_spec(config.sim)
    return report.shipped(where, library, reading_misses(spec, library))


def _figures(config, run, library: SkillLibrary, repels, codes, num_codes):
    import matplotlib.pyplot as plt

    from mjxcoach.sim import render

    out = []
    # one instruction picture per skill (Fig. 2: blue = serve s0, red = hitting state s_h)
    skill_dir = run.figures / "skills"
    paths = skill_paths(analytic.table_spec(config.sim), library)
    for k in range(library.num_skills):
        fig, ax = plt.subplots(figsize=(6, 3))
        instruction_picture(config.sim, library, k, ax, paths[k])
        save_figure(fig, skill_dir / f"skill_{k:02d}.png")
    n = library.num_skills
    cols = 5
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 2.2 * rows))
    for k, ax in enumerate(np.ravel(axes)):
        if k < n:
            instruction_picture(config.sim, library, k, ax, paths[k])
        else:
            ax.axis("off")
    out.append(("all skills", save_figure(fig, run.figures / "skills_sheet.png")
                .relative_to(run.path)))
    # the (s0, s_h) dataset
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.5))
    s0, sh, ok = np.asarray(repels.s0), np.asarray(repels.s_h), np.asarray(repels.success)
    axes[0].scatter(-s0[:, 2], s0[:, 3], c=np.where(ok, "tab:green", "tab:red"), s=6)
    axes[0].set(xlabel="serve speed toward the learner |vx| (m/s)", ylabel="serve vy (m/s)",
                title="serves (green: repelled into the goal)")
    axes[1].quiver(sh[ok, 0], sh[ok, 1], sh[ok, 2], sh[ok, 3], codes, cmap="tab20",
                   angles="xy", scale_units="xy", scale=8, width=0.003)
    render.render_state(config.sim, np.array([np.nan, np.nan]), ax=axes[1])
    axes[1].set_title("hitting states s_h of successful repels (colour: code)")
    out.append(("dataset", save_figure(fig, run.figures / "dataset.png").relative_to(run.path)))
    fig, ax = plt.subplots(figsize=(6, 2.5))
    ax.bar(np.arange(num_codes), np.bincount(codes, minlength=num_codes))
    ax.set(xlabel="code", ylabel="successful repels", title="codebook usage")
    out.append(("codebook usage", save_figure(fig, run.figures / "codebook_usage.png")
                .relative_to(run.path)))
    return out


def instruction_picture(sim_config, library: SkillLibrary, k: int, ax, path=None):
    """The paper's Fig. 2 instruction: table, serve s0 (blue arrow), hitting state s_h (red)
    and the puck's expected path from it (dashed, each rim bounce marked) into the goal.
    ``path`` is the skill's path (``library.skill_paths``; computed when not given)."""
    from mjxcoach.sim import render

    s0, sh = np.asarray(library.s0[k]), np.asarray(library.s_h[k])
    if path is None:
        path = skill_paths(analytic.table_spec(sim_config), library)[k]
    render.render_state(sim_config, s0[:2], ax=ax)
    pts = np.asarray(path)
    ax.plot(pts[:, 0], pts[:, 1], ls="--", color="tab:red", lw=1.2, zorder=3)
    if len(pts) > 2:
        ax.plot(pts[1:-1, 0], pts[1:-1, 1], "o", color="tab:red", ms=4, zorder=3)
    render.draw_arrow(ax, s0[:2], s0[2:], "tab:blue")
    render.draw_arrow(ax, sh[:2], sh[2:], "tab:red")
    family = FAMILIES[int(library.family[k])].replace("_", " ")
    ax.set_title(f"skill {k} ({family}): serve ({s0[2]:.2f}, {s0[3]:.2f}) m/s", fontsize=8)
