"""The skills stage's report section (``python train.py skills``): the prose of a trained run and
of a ``--from-checkpoint`` run, and the table of the library's skills."""

from __future__ import annotations

import numpy as np

from mjxcoach.skills.library import FAMILIES, SkillLibrary


def experts_origin(origin) -> str:
    """The experts a skills stage rolled out, in words (``origin``: an
    :class:`mjxcoach.artifacts.Origin` of a population found)."""
    return f"the expert population at `{origin.shown}` ({', '.join(origin.families)})"


def trained(source: str, success, vqvae_config, history: list[dict], codes,
            library: SkillLibrary, figures, misses=None) -> str:
    """The section of a run that rolled out ``source`` (``success``: per serve) and fit the
    VQ-VAE (``history``: its logged steps; ``codes``: the code of each successful repel);
    ``figures``: (name, path relative to the run directory) pairs."""
    c = vqvae_config
    last = history[-1] if history else {}
    lines = [
        f"Rolled out {source} on {len(success)} serves: {success.mean():.1%} repelled into the "
        f"goal; {int(success.sum())} successful repels train the VQ-VAE (K = {c.num_codes}"
        f", {'EMA' if c.ema else 'gradient'} codebook, dead-code restart "
        f"{'on' if c.dead_code_restart else 'off'}).",
        "",
        f"VQ-VAE after {last.get('step', 0)} steps: reconstruction "
        f"{last.get('reconstruction', 0):.3f} (eq. 3, normalised units), perplexity "
        f"{last.get('perplexity', 0):.1f}, "
        f"{int(last.get('codes_in_use', 0))} codes in use; {len(np.unique(codes))} codes hold "
        f"the data.",
        "",
        f"Library: {library.num_skills} skills ([skills.json](skills.json)).",
        "",
        *skill_table(library, misses),
    ]
    lines += ["", *(f"![{name}]({path})" for name, path in figures)]
    return "\n".join(lines)


def shipped(where: str, library: SkillLibrary, misses=None) -> str:
    """The section of a ``--from-checkpoint`` run that copied the library shipped in ``where``."""
    lines = [
        f"Skill library: the shipped checkpoint `{where}` (--from-checkpoint; no expert "
        f"rollouts, no VQ-VAE training): {library.num_skills} skills "
        "([skills.json](skills.json)), expert success by serve region in "
        "[regions.json](regions.json).",
        "",
        *skill_table(library, misses),
        "",
        "![all skills](figures/skills_sheet.png)",
    ]
    return "\n".join(lines)


def skill_table(library: SkillLibrary, misses=None) -> list[str]:
    """One row per skill (family, serve, hitting state, support, expert success), then the
    count per family and, given ``misses`` (``skills.library.reading_misses``), the skills
    that miss when read off the picture or copied as drawn from the learner's contact point."""
    lines = [
        "| skill | family | serve (vx, vy) m/s | hit position (x, y) m | hit velocity (vx, vy) "
        "m/s | support | expert success |",
        "|---|---|---|---|---|---|---|",
    ]
    for k in range(library.num_skills):
        s0, sh = np.asarray(library.s0[k]), np.asarray(library.s_h[k])
        lines.append(f"| {k} | {FAMILIES[int(library.family[k])]} | ({s0[2]:.2f}, {s0[3]:.2f}) "
                     f"| ({sh[0]:.2f}, {sh[1]:.2f}) | ({sh[2]:.2f}, {sh[3]:.2f}) | "
                     f"{int(library.support[k])} | {float(library.expert_success[k]):.2f} |")
    counts = np.bincount(np.asarray(library.family), minlength=len(FAMILIES))
    lines += ["", "Families: " + ", ".join(f"{n} {f.replace('_', ' ')}"
                                           for f, n in zip(FAMILIES, counts)) + "."]
    if misses is not None:
        def listed(ks):
            return "skills " + ", ".join(str(k) for k in ks) if ks else "none"
        lines += ["", "Read off the picture by a noise-free player on the learner's hitting "
                  "line (`skills.library.reading_misses`, analytic round model): playing the "
                  f"drawn family misses {listed(misses['read'])}; copying the arrow as drawn "
                  f"misses {listed(misses['copied'])}."]
    return lines
