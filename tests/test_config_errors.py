"""as_config_error / check_optimizer: a built object's refusal re-raised under config keys.

linearised and lsr_box_stacking both build their stages' objects from config nodes before
anything runs; these are the one place that turns the objects' field names into the keys a
user can find in the YAML.
"""

from __future__ import annotations

import pytest

from trl_staterep.training import check_optimizer
from trl_staterep.validation import as_config_error


@pytest.mark.parametrize(
    "message, keys, node, expected",
    [
        # a field leading the message, bare, after a word, after an owner's dot or colon
        ("lr must be > 0", {"lr": "train.lr"}, None, "train.lr must be > 0"),
        ("optimizer lr must be > 0", {"lr": "t.opt.lr"}, "t.opt", "t.opt.lr must be > 0"),
        ("EncoderConfig.width must be >= 1", {"width": "m.w"}, None, "m.w must be >= 1"),
        ("Roadmap: size must be >= 2", {"size": "roadmap.size"}, None, "roadmap.size must be >= 2"),
        # a field with another as its suffix: the longer one is meant
        (
            "EncoderConfig.decoder_width must be >= 1",
            {"width": "m.width", "decoder_width": "m.decoder_width"},
            None,
            "m.decoder_width must be >= 1",
        ),
        # a field named inside the message: its key leads
        (
            "got an unexpected keyword 'momentumm'",
            {"momentumm": "o.momentumm"},
            "o",
            "o.momentumm: got an unexpected keyword 'momentumm'",
        ),
        # none named: the node, else every key
        ("Invalid beta", {"lr": "o.lr"}, "o", "o: Invalid beta"),
        ("Invalid beta", {"lr": "o.lr", "name": "o.name"}, None, "o.lr, o.name: Invalid beta"),
        # a list of accepted fields names many: the node, not all of them
        (
            "unknown ['foo']; accepted: ['lr', 'name']",
            {"lr": "o.lr", "name": "o.name"},
            "o",
            "o: unknown ['foo']; accepted: ['lr', 'name']",
        ),
        # a message already led by its key is left as it is
        ("train.lr: too big", {"lr": "train.lr"}, None, "train.lr: too big"),
    ],
)
def test_as_config_error_names_the_config_keys(message, keys, node, expected):
    err = as_config_error(ValueError(message), keys, node=node)
    assert isinstance(err, ValueError) and str(err) == expected


def test_as_config_error_owner_leads_once():
    err = as_config_error(ValueError("lr must be > 0"), {"lr": "train.lr"}, owner="rec")
    assert str(err) == "rec: train.lr must be > 0"
    again = as_config_error(err, {"lr": "train.lr"}, owner="rec")
    assert str(again) == "rec: train.lr must be > 0"
    assert str(as_config_error(TypeError("bad"), {}, owner="rec")) == "rec: bad"


@pytest.mark.parametrize(
    "spec, match",
    [
        ({"name": "adam", "lr": -1.0}, r"^rec: train\.optimizer\.lr must be a finite number > 0"),
        ({"name": "foo"}, r"^rec: train\.optimizer\.name must be one of"),
        ({"name": "adam", "momentumm": 0.9}, r"^rec: train\.optimizer\.momentumm: .*momentumm"),
        ({"name": "adam", "betas": [2.0, 0.0]}, r"^rec: train\.optimizer: .*beta"),
        ({"name": "sgd", "lr": "fast"}, r"^rec: train\.optimizer\.lr must be a finite number"),
    ],
)
def test_check_optimizer_refuses_what_make_optimizer_refuses(spec, match):
    with pytest.raises(ValueError, match=match):
        check_optimizer(spec, "train.optimizer", owner="rec")


def test_check_optimizer_takes_good_specs_and_keys_elsewhere():
    check_optimizer(None)
    check_optimizer({"name": "sgd", "lr": 0.1, "momentum": 0.9}, "train.optimizer")
    with pytest.raises(ValueError, match=r"^kuka\.lr must be a finite number > 0, got 0\.0"):
        check_optimizer({"name": "adam", "lr": 0.0}, {"lr": "kuka.lr"})
