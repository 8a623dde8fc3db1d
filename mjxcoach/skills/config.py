"""Config of the `skills` section: expert rollouts -> (s0, s_h) -> VQ-VAE -> skill library."""

from __future__ import annotations

import ml_collections

from mjxcoach.config import require, require_positive, require_range


def default_config() -> ml_collections.ConfigDict:
    c = ml_collections.ConfigDict()
    c.expert_checkpoint = ""  # "" = the expert stage of this run, else mjxcoach/checkpoints/expert
    # an expert trained in this run that scores less on held-out serves is passed over for the
    # shipped one (or the scripted striker), e.g. the tiny CPU expert of the quick preset
    c.min_expert_success = 0.5

    c.collect = ml_collections.ConfigDict()
    c.collect.n_serves = 256  # serves rolled out in one batched call
    c.collect.grid = False  # True: a (sqrt n) x (sqrt n) grid of the serve range

    c.vqvae = ml_collections.ConfigDict()
    c.vqvae.num_codes = 64  # K
    c.vqvae.code_dim = 8  # dimension of a codebook vector
    c.vqvae.hidden = (64, 64)  # hidden layer widths of the encoder and the decoder
    c.vqvae.beta = 0.25  # commitment weight, eq. 5
    c.vqvae.squared = False  # False: the paper's L2 norms (eqs. 3-5); True: squared errors
    c.vqvae.ema = False  # EMA codebook updates instead of the quantisation loss
    c.vqvae.ema_decay = 0.99  # decay of the EMA codebook updates
    c.vqvae.dead_code_restart = True  # re-seed codes unused for a while from encoder outputs
    c.vqvae.dead_code_threshold = 1e-3  # EMA usage share below which a code counts as dead
    c.vqvae.min_std = 0.02  # m or m/s: features varying less are not scaled up to unit variance
    c.vqvae.learning_rate = 1e-3  # Adam step size
    c.vqvae.batch_size = 128  # pairs per training step
    c.vqvae.num_steps = 2000  # training steps
    c.vqvae.steps_per_chunk = 500  # one jitted call, one checkpoint, one progress-bar tick

    c.library = ml_collections.ConfigDict()
    c.library.num_skills = 15  # the paper: "sample 15 sub-skills"
    c.library.merge_threshold = 0.1  # normalised state distance under which codes merge
    return c


# tuple fields of any length (every other tuple keeps its default length: mjxcoach.config)
VARIABLE_LENGTH = ("vqvae.hidden",)

PRESETS = {
    "quick": {"collect.n_serves": 256, "vqvae.num_steps": 1000},
    "paper": {"collect.n_serves": 4096, "vqvae.num_steps": 5000},
    "full": {"collect.n_serves": 65536, "vqvae.num_steps": 20000, "vqvae.num_codes": 128},
}


def validate(c: ml_collections.ConfigDict) -> None:
    p = "skills"
    require_positive(c, p, "collect.n_serves", "vqvae.num_codes", "vqvae.code_dim",
                     "vqvae.learning_rate", "vqvae.batch_size", "vqvae.num_steps",
                     "vqvae.steps_per_chunk", "library.num_skills", "vqvae.min_std")
    require_range(c, p, "vqvae.beta", 0.0, None)
    require_range(c, p, "min_expert_success", 0.0, 1.0)
    require_range(c, p, "vqvae.ema_decay", 0.0, 0.99999)
    require_range(c, p, "library.merge_threshold", 0.0, None)
    require(all(h > 0 for h in c.vqvae.hidden), "skills.vqvae.hidden", c.vqvae.hidden,
            "every layer width must be > 0")
    require(c.vqvae.num_codes >= c.library.num_skills, "skills.vqvae.num_codes",
            c.vqvae.num_codes,
            f"must be >= skills.library.num_skills={c.library.num_skills} (K codes can give at "
            "most K skills): raise num_codes or lower num_skills")
