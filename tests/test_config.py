"""Config assembly, presets, dotted overrides and the errors they give."""

import json

import pytest

from mjxcoach import config as config_lib
from mjxcoach.config import ConfigError


def test_presets_build_and_validate():
    for preset in config_lib.PRESETS:
        c = config_lib.get_config(preset)
        assert c.preset == preset
    assert config_lib.get_config("paper").sim.num_envs > config_lib.get_config("quick").sim.num_envs


def test_override_converts_types_and_locks():
    c = config_lib.get_config("quick", ["sim.physics.dt=0.001", "sim.physics.control_dt=0.02",
                                        "sim.serve.vy=[-0.1, 0.1]"])
    assert c.sim.physics.dt == 0.001 and isinstance(c.sim.serve.vy, tuple)
    with pytest.raises(AttributeError):
        c.sim.new_field = 1  # locked


def test_named_subsection_expands():
    c = config_lib.get_config("quick", ["sim.table=ahc"])
    assert (c.sim.table.length, c.sim.table.width) == (1.948, 1.038)
    # the arm is the AHC planar robot at the AHC scale
    assert c.sim.expert.link_lengths == (0.55, 0.44, 0.44)


@pytest.mark.parametrize(
    "override, field",
    [
        ("sim.table.length=0", "sim.table.length"),
        ("sim.table.width=-1", "sim.table.width"),
        ("sim.goal.center=(2.0, 0.0)", "sim.goal.center"),
        ("sim.serve.speed_x=(0.0, 0.0)", "sim.serve.speed_x"),
        ("sim.num_envs=0", "sim.num_envs"),
        ("sim.physics.control_dt=0.003", "sim.physics.control_dt"),
        ("sim.table.rim_restitution=1.5", "sim.table.rim_restitution"),
        ("sim.physics.impl=cuda", "sim.physics.impl"),
        ("sim.physics.warp_worlds=0", "sim.physics.warp_worlds"),
        ("sim.physics.warp_graph_mode=cuda", "sim.physics.warp_graph_mode"),
        ("imitation.cohort.session_seconds=(300,)", "imitation.cohort.session_seconds"),
        ("imitation.cohort.session_seconds=(200.5, 300)", "imitation.cohort.session_seconds"),
        ("imitation.child.knowledge=(0.2, 0.5, 0.9)", "imitation.child.knowledge"),
        ("imitation.direct.ridges=(1.0, 'a')", "imitation.direct.ridges"),
        ("imitation.loop.models=direct", "imitation.loop.models"),
        ("teach.protocol.participants_per_group=1", "teach.protocol.participants_per_group"),
        ("preset=paper", "--preset paper"),
    ],
)
def test_bad_values_name_the_field(override, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        config_lib.get_config("quick", [override])


@pytest.mark.parametrize("value", ["-1", "2.5"])
def test_teach_power_chunk_is_a_count_of_replications(value):
    with pytest.raises(ConfigError, match=r"teach\.power\.chunk.*(>= 0|must be a int)"):
        config_lib.get_config("quick", [f"teach.power.chunk={value}"])
    assert config_lib.get_config("quick", ["teach.power.chunk=0"]).teach.power.chunk == 0


def test_warp_without_warp_lang_is_one_line_naming_the_extra(monkeypatch):
    import importlib.util

    find_spec = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "warp" else find_spec(name, *a))
    with pytest.raises(ConfigError) as err:
        config_lib.get_config("quick", ["sim.physics.impl=warp"])
    assert str(err.value) == ("sim.physics.impl='warp' is invalid: needs warp-lang: "
                              "pip install 'mjxcoach[warp]'")


def test_teach_replications_is_gone():  # it was validated but never read
    with pytest.raises(ConfigError, match="unknown config key 'teach.replications'"):
        config_lib.get_config("quick", ["teach.replications=3"])


def test_unknown_key_and_preset():
    with pytest.raises(ConfigError, match="unknown config key 'sim.num_env'.*sim.num_envs"):
        config_lib.get_config("quick", ["sim.num_env=4"])
    with pytest.raises(ConfigError, match="quick, paper, full"):
        config_lib.get_config("fast")
    # nothing close: the message lists what the deepest existing section holds
    config = config_lib.default_config()
    for key, where, section in [("sim.zzz", "keys in sim", config.sim),
                                ("rl.ppo.qqqqq", "keys in rl.ppo", config.rl.ppo),
                                ("foo", "top-level keys", config),
                                ("foo.bar", "top-level keys", config)]:
        with pytest.raises(ConfigError) as e:
            config_lib.get_config("quick", [f"{key}=1"])
        message = str(e.value)
        assert f"unknown config key {key!r}; {where}: " in message, message
        listed = message.split(f"{where}: ", 1)[1].split(", ")
        real = [k + (".*" if isinstance(v, type(config)) else "") for k, v in section.items()]
        if len(real) > 12:  # the first twelve, then how many more
            assert listed == [*real[:12], f"... ({len(real) - 12} more)"], message
        else:
            assert listed == real, message
    with pytest.raises(ConfigError, match=r"keys in sim: .*num_envs.*table\.\*"):
        config_lib.get_config("quick", ["sim.zzz=1"])
    with pytest.raises(ConfigError, match=r"top-level keys: imitation\.\*, io\.\*, preset, rl\.\*, "
                       r"seed, sim\.\*, skills\.\*, teach\.\*$"):
        config_lib.get_config("quick", ["foo=1"])
    with pytest.raises(ConfigError, match="must be a int"):
        config_lib.get_config("quick", ["sim.num_envs=many"])


def test_json_round_trip():
    c = config_lib.get_config("paper", ["sim.table=ahc"])
    assert config_lib.from_json(config_lib.to_json(c)) == c


def test_every_config_key_says_what_it_means():
    # the comments of each section's default_config are its field docs (train.py STAGE --help)
    config = config_lib.default_config()
    for section in config_lib.SECTIONS:
        docs = config_lib.field_docs(section)
        keys = config_lib.all_keys(config[section])
        assert [k for k in keys if k not in docs] == [], section
    docs = config_lib.field_docs("teach")  # through the alias of `s = c.learner.strategy = ...`
    assert docs["learner.strategy.trust"].startswith("initial trust in the instruction")
    assert docs["protocol.trial"] == "rounds before teaching, the baseline (the paper: 30)"
    assert config_lib.field_docs("rl")["ppo.reset_every"].startswith("env steps one pre-drawn")


def test_a_saved_config_is_a_base(tmp_path):
    saved = config_lib.get_config("paper", ["seed=3", "teach.learner.model=motor"])
    path = tmp_path / "config.json"
    path.write_text(config_lib.to_json(saved))
    assert config_lib.load_config(path) == saved
    again = config_lib.load_config(path, ["seed=4"])
    assert again.seed == 4 and again.preset == "paper" and again.teach.learner.model == "motor"
    # a key this version does not know is named; a retired one is dropped
    data = json.loads(path.read_text())
    data["teach"]["replications"] = 9
    path.write_text(json.dumps(data))
    assert config_lib.load_config(path) == saved
    data["rl"]["ppo"]["bogus"] = 1
    path.write_text(json.dumps(data))
    with pytest.raises(ConfigError, match=r"rl\.ppo\.bogus \(in --config .*\) is not a config "
                       r"key of this version; keys in rl\.ppo: "):
        config_lib.load_config(path)
    data = json.loads(config_lib.to_json(saved))
    data["sim"]["table"]["length"] = -1.0  # validated like --set
    path.write_text(json.dumps(data))
    with pytest.raises(ConfigError, match=r"sim\.table\.length"):
        config_lib.load_config(path)
    path.write_text("{not json")
    with pytest.raises(config_lib.InputError, match="not JSON"):
        config_lib.load_config(path)
    with pytest.raises(config_lib.InputError, match="cannot be read"):
        config_lib.load_config(tmp_path / "missing.json")


@pytest.mark.parametrize("override, needle", [
    ("rl.ppo.learning_rate=1e999", "rl.ppo.learning_rate=inf is invalid: must be a finite number"),
    ("seed=99999999999999999999", "must lie within +-2147483647"),
    ("sim.num_envs=100000000000", "sim.num_envs=100000000000 is invalid: must lie within"),
    ("imitation.cohort.session_seconds=('a','b')", "must be a tuple of numbers like (210, 270)"),
    ("sim.expert.joint_limits=((1,2),(3,),(4,5))", "must be a tuple of pairs"),
    ("imitation.direct.ridges=(1.0,1e999)", "must be a finite number"),
    ("rl.atacom.slack_beta=1e39", "rl.atacom.slack_beta=1e+39 is invalid: must lie within "
     "+-3.4e+38 (a 32-bit float)"),
])
def test_values_of_the_wrong_kind_or_size_are_one_line_errors(override, needle):
    with pytest.raises(ConfigError) as err:
        config_lib.get_config("quick", [override])
    assert needle in str(err.value) and "\n" not in str(err.value)
    with pytest.raises(ConfigError, match="max_time_s=nan is invalid: must be a finite number"):
        config_lib.get_config("quick", {"sim.physics.max_time_s": float("nan")})  # as JSON can



def test_every_tuple_field_of_another_length_is_refused_or_works():
    """Each tuple field given one value fewer, one more, none, or inner tuples one shorter: a
    one-line ConfigError naming the field, or (only for the fields of any length) a config
    that holds the value; never another exception."""
    fields = {k: v for k, v in config_lib.flat_items(config_lib.get_config("quick"))
              if isinstance(v, tuple)}
    fixed = {k for k in fields if ".".join(k.split(".")[1:]) not in getattr(
        config_lib._section(k.split(".")[0]), "VARIABLE_LENGTH", ())}
    assert {"sim.serve.speed_x", "sim.goal.center", "teach.learner.motor.trust"} <= fixed
    assert "rl.network.policy_hidden" not in fixed
    for key, value in fields.items():
        variants = [value[:-1], value + value[-1:], ()] if value else [(1,), ("a",), ((1,),)]
        if value and isinstance(value[0], tuple):
            variants.append(tuple(v[:-1] for v in value))
        for variant in variants:
            try:
                config = config_lib.get_config("quick", {key: variant})
            except ConfigError as err:
                assert key in str(err) and "\n" not in str(err)
            else:
                assert key not in fixed, (key, variant)
                assert dict(config_lib.flat_items(config))[key] == variant
