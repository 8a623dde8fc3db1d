"""`python train.py skills`: expert rollouts -> (s0, s_h) -> VQ-VAE -> 15 teachable skills.

Writes ``repels.npz`` (every rolled-out serve: s0, s_h, success), ``regions.json`` (expert
success per serve region), ``skills.json`` (DESIGN.md's fields), VQ-VAE checkpoints, figures
(the dataset, codebook usage, one instruction picture per skill as in the paper's Fig. 2 and a
sheet with all of them) and a report section.
With ``--from-checkpoint`` it trains nothing: it copies the shipped ``checkpoints/skills/``
(``skills.json``, ``regions.json``, ``figures/skills_sheet.png``) into the run directory, after
checking that the library was discovered on this run's table (``_MUST_MATCH``); the study stage
of an ``all`` run then reads that ``skills.json``.
"""

from __future__ import annotations

import json
import pathlib
import shutil

import jax
import numpy as np

from mjxcoach import config as config_lib
from mjxcoach.io.figures import save_figure
from mjxcoach.rl import networks
from mjxcoach.rl import stage as rl_stage
from mjxcoach.rl.networks import ExpertError
from mjxcoach.sim import AirHockeyEnv
from mjxcoach.skills import collect, discover, vqvae
from mjxcoach.skills.library import SkillLibrary, load_json, save_json

SHIPPED_EXPERT = rl_stage.SHIPPED  # checkpoints/expert/
SHIPPED = pathlib.Path(__file__).resolve().parents[2] / "checkpoints" / "skills"
# what --from-checkpoint copies: file in SHIPPED -> path inside the run directory
SHIPPED_FILES = {"skills.json": "skills.json", "regions.json": "regions.json",
                 "skills_sheet.png": "figures/skills_sheet.png"}


def _expert_policy(config, options):
    """(description, env, policy(state, aux), aux_fn(key, n)) for the rollouts.

    The expert named in ``skills.expert_checkpoint``, else this run's expert stage, else the
    shipped ``checkpoints/expert/``; if no expert checkpoint exists yet, the scripted arm
    striker stands in (and the report says so).
    """
    def expert_folder(path):
        # an expert folder (as save_expert writes it), or a run directory holding one in
        # expert/ (a run that loaded the shipped expert holds none and is skipped)
        folder = path / "expert" if (path / "expert" / "sizes.json").exists() else path
        return folder if (folder / "sizes.json").exists() else None

    candidates = []
    if config.skills.expert_checkpoint:
        named = pathlib.Path(config.skills.expert_checkpoint)
        if expert_folder(named) is None:
            raise ExpertError(
                f"skills.expert_checkpoint={config.skills.expert_checkpoint!r}: no expert there "
                "(expected a folder with sizes.json, config.json and params/, as `train.py "
                "expert` writes)")
        candidates.append(named)
    if "expert" in options.inputs:
        run_expert = pathlib.Path(options.inputs["expert"])
        score = _eval_success(run_expert)
        if score is not None and score < config.skills.min_expert_success:
            print(f"[skills] this run's expert repels {score:.0%} of held-out serves (< "
                  f"skills.min_expert_success={config.skills.min_expert_success:.0%}): using "
                  "the shipped expert, or the scripted striker where none ships, instead")
        else:
            candidates.append(run_expert)
    candidates.append(SHIPPED_EXPERT)
    for path in candidates:
        folder = expert_folder(path)
        if folder is not None:
            env, policy = load_expert_policy(folder, config)
            return f"the trained expert at `{folder}`", env, _ignore_aux(policy), None
    env = AirHockeyEnv(config.sim)
    return ("the scripted arm striker (no trained expert checkpoint yet), with a random aim per "
            "serve: direct or banked off either side rim, 1.0-1.6 m/s",
            env, collect.scripted_expert(env), collect.random_aims)


# fields of the sim config an expert must have been trained with to be used in this env
_MUST_MATCH = ("table.length", "table.width", "goal.center", "goal.size",
               "serve.distance_from_coach_end", "expert.link_lengths", "expert.base_x",
               "physics.control_dt")


def load_expert_policy(folder, config):
    """(env, policy(state) -> action) of a saved expert; its sim config must match ours."""
    expert, trained, network = networks.load_expert(folder)
    key, ours, theirs = table_mismatch(config, trained)
    if key is not None:
        raise discover.SkillDiscoveryError(
            f"the expert at {folder} was trained with sim.{key}={theirs!r} but this run has "
            f"sim.{key}={ours!r}: train an expert for this table (python train.py expert "
            f"--set sim.{key}=...) or run with --set sim.{key}={theirs!r}")
    env = rl_stage.build_env(trained)
    networks.check_fits(expert, env, folder)
    act = networks.expert_policy(network, expert)
    return env, lambda state: act(state.obs)


def table_mismatch(config, other):
    """(key, ours, theirs) of the first ``_MUST_MATCH`` field that differs, else Nones."""
    for key in _MUST_MATCH:
        ours, theirs = config.sim, other.sim
        for part in key.split("."):
            ours, theirs = ours[part], theirs[part]
        if ours != theirs:
            return key, ours, theirs
    return None, None, None


def shipped_table_mismatch(config, shipped: pathlib.Path = SHIPPED):
    """:func:`table_mismatch` against the table the library in ``shipped`` was discovered on
    (its ``config.json``); Nones where the folder has no config.json."""
    if not (shipped / "config.json").exists():
        return None, None, None
    return table_mismatch(config, config_lib.from_json((shipped / "config.json").read_text()))


def load_shipped(config, run, shipped: pathlib.Path = SHIPPED) -> SkillLibrary:
    """Copy the shipped skill library (``SHIPPED_FILES``) into ``run``; -> the library.

    Refused, naming the folder or field, when a file is missing or the library was discovered
    on another table than this run's.
    """
    missing = [name for name in SHIPPED_FILES if not (shipped / name).exists()]
    if missing:
        raise discover.SkillDiscoveryError(
            f"--from-checkpoint: no shipped skill library at {shipped} (missing "
            f"{', '.join(missing)}); discover one with `python train.py skills --preset paper` "
            "and copy its run's skills.json, regions.json, config.json and "
            "figures/skills_sheet.png there, or run without --from-checkpoint")
    library = load_json(shipped / "skills.json")  # validates it before anything is copied
    key, ours, theirs = shipped_table_mismatch(config, shipped)
    if key is not None:
        raise discover.SkillDiscoveryError(
            f"--from-checkpoint: the shipped skill library at {shipped} was discovered with "
            f"sim.{key}={theirs!r} but this run has sim.{key}={ours!r}: run with "
            f"--set sim.{key}={theirs!r}, or without --from-checkpoint to discover skills "
            "for this table")
    for name, target in SHIPPED_FILES.items():
        (run.path / target).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(shipped / name, run.path / target)
    return library


def _eval_success(run_dir: pathlib.Path) -> float | None:
    path = run_dir / "eval.json"
    return json.loads(path.read_text())["success_rate"] if path.exists() else None


def _ignore_aux(policy):
    return lambda state, _aux: policy(state)


def run(config, run, options) -> str:
    if options.from_checkpoint:
        return _run_shipped(config, run)
    c = config.skills
    key = jax.random.PRNGKey(config.seed)
    k_serve, k_aim, k_roll, k_vq = jax.random.split(key, 4)
    source, env, policy, aux_fn = _expert_policy(config, options)
    print(f"[skills] rolling out {source}")
    serves = collect.make_serves(config, k_serve)
    aux = None if aux_fn is None else aux_fn(k_aim, serves.shape[0])
    repels = jax.device_get(collect.make_collect(env, policy)(serves, k_roll, aux))
    np.savez(run.path / "repels.npz", **repels._asdict())
    regions = collect.success_by_region(repels, config.sim)
    run.write_json("regions.json", regions)
    success = np.asarray(repels.success)
    run.log(stage="collect", n_serves=len(success), success_rate=float(success.mean()))
    if not success.any():
        raise discover.SkillDiscoveryError(
            f"the expert repelled none of the {len(success)} serves into the goal; train it "
            "longer (python train.py expert --preset paper) or use the shipped skill library "
            "(python train.py skills --from-checkpoint)")
    data = np.concatenate([repels.s0, repels.s_h], axis=1)[success]
    model, params, normalizer, history = vqvae.fit(c.vqvae, data, k_vq, run=run,
                                                   resume=options.resume)
    library = discover.build_library(c, model, params, normalizer, repels.s0, repels.s_h,
                                     success)
    save_json(library, run.path / "skills.json")
    codes = np.asarray(vqvae.assign(model, params, normalizer.normalize(data)))
    figs = _figures(config, run, library, repels, codes, c.vqvae.num_codes)
    last = history[-1] if history else {}
    lines = [
        f"Rolled out {source} on {len(success)} serves: {success.mean():.1%} repelled into the "
        f"goal; {int(success.sum())} successful repels train the VQ-VAE (K = {c.vqvae.num_codes}"
        f", {'EMA' if c.vqvae.ema else 'gradient'} codebook, dead-code restart "
        f"{'on' if c.vqvae.dead_code_restart else 'off'}).",
        "",
        f"VQ-VAE after {last.get('step', 0)} steps: reconstruction "
        f"{last.get('reconstruction', 0):.3f} (eq. 3, normalised units), perplexity "
        f"{last.get('perplexity', 0):.1f}, "
        f"{int(last.get('codes_in_use', 0))} codes in use; {len(np.unique(codes))} codes hold "
        f"the data.",
        "",
        f"Library: {library.num_skills} skills ([skills.json](skills.json)).",
        "",
        *_skill_table(library),
    ]
    lines += ["", *(f"![{name}]({path})" for name, path in figs)]
    return "\n".join(lines)


def _run_shipped(config, run) -> str:
    """--from-checkpoint: the shipped library instead of rollouts and VQ-VAE training."""
    library = load_shipped(config, run)
    where = f"checkpoints/{SHIPPED.name}/"
    print(f"[skills] --from-checkpoint: using the shipped skill library {where} (no rollouts, "
          "no VQ-VAE training)")
    run.log(stage="skills", source="shipped", checkpoint=str(SHIPPED),
            num_skills=library.num_skills)
    lines = [
        f"Skill library: the shipped checkpoint `{where}` (--from-checkpoint; no expert "
        f"rollouts, no VQ-VAE training): {library.num_skills} skills "
        "([skills.json](skills.json)), expert success by serve region in "
        "[regions.json](regions.json).",
        "",
        *_skill_table(library),
        "",
        "![all skills](figures/skills_sheet.png)",
    ]
    return "\n".join(lines)


def _skill_table(library: SkillLibrary) -> list[str]:
    lines = [
        "| skill | serve (vx, vy) m/s | hit position (x, y) m | hit velocity (vx, vy) m/s | "
        "support | expert success |",
        "|---|---|---|---|---|---|",
    ]
    for k in range(library.num_skills):
        s0, sh = np.asarray(library.s0[k]), np.asarray(library.s_h[k])
        lines.append(f"| {k} | ({s0[2]:.2f}, {s0[3]:.2f}) | ({sh[0]:.2f}, {sh[1]:.2f}) | "
                     f"({sh[2]:.2f}, {sh[3]:.2f}) | {int(library.support[k])} | "
                     f"{float(library.expert_success[k]):.2f} |")
    return lines


def _figures(config, run, library: SkillLibrary, repels, codes, num_codes):
    import matplotlib.pyplot as plt

    from mjxcoach.sim import render

    out = []
    # one instruction picture per skill (Fig. 2: blue = serve s0, red = hitting state s_h)
    skill_dir = run.figures / "skills"
    for k in range(library.num_skills):
        fig, ax = plt.subplots(figsize=(6, 3))
        instruction_picture(config.sim, library, k, ax)
        save_figure(fig, skill_dir / f"skill_{k:02d}.png")
    n = library.num_skills
    cols = 5
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 2.2 * rows))
    for k, ax in enumerate(np.ravel(axes)):
        if k < n:
            instruction_picture(config.sim, library, k, ax)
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


def instruction_picture(sim_config, library: SkillLibrary, k: int, ax):
    """The paper's Fig. 2 instruction: table, serve s0 (blue arrow), hitting state s_h (red)."""
    from mjxcoach.sim import render

    s0, sh = np.asarray(library.s0[k]), np.asarray(library.s_h[k])
    render.render_state(sim_config, s0[:2], ax=ax)
    render.draw_arrow(ax, s0[:2], s0[2:], "tab:blue")
    render.draw_arrow(ax, sh[:2], sh[2:], "tab:red")
    ax.set_title(f"skill {k}: serve ({s0[2]:.2f}, {s0[3]:.2f}) m/s", fontsize=8)
