"""exotraj train --config FILE.toml: the file's options are the defaults, flags override them."""

import pytest

from exotraj.cli import main
from exotraj.models.registry import read_payload

CONFIG = """
model = "fastfm"
dataset = "synthetic"
train-subjects = ["S01", "S02"]
test-subjects = "S03"
obs-steps = 50
max-steps = 4
val-every = 2
batch-size = 8
lr = 0.002
threads = 1
no-progress = true
no-tensorboard = true

[set]
d_model = 16
n_heads = 2
enc_layers = 1
dec_layers = 1
d_ff = 32
head_hidden = 32
alpha = 2.5
"""


def test_config_file_and_flags_override(tmp_path):
    cfg = tmp_path / "train.toml"
    cfg.write_text(CONFIG)
    run = tmp_path / "run"
    assert main(["train", "--config", str(cfg), "--out", str(run), "--max-steps", "2", "--set", "alpha=1.5"]) == 0
    p = read_payload(run)
    tc = p["extra"]["train_config"]
    assert tc["max_steps"] == 2 and tc["lr"] == 0.002 and tc["batch_size"] == 8 and tc["tensorboard"] is False
    assert p["config"]["alpha"] == 1.5 and p["config"]["d_model"] == 16
    assert p["extra"]["train_subjects"] == ["S01", "S02"] and p["timing"]["obs_steps"] == 50
    assert not (run / "tb").exists()


@pytest.mark.parametrize("text, msg", [
    ('model = "fastfm"\nlearning-rate = 0.1\n', "unknown option 'learning-rate'"),
    ('model = "fastfm"\nmax-steps = 2.5\n', "max-steps must be an integer"),
    ('model = "nope"\n', "model must be one of"),
    ('model = "fastfm"\nno-progress = 1\n', "no-progress is a switch"),
    ('model = "fastfm\n', "not valid TOML"),
])
def test_config_errors(tmp_path, capsys, text, msg):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    assert main(["train", "--config", str(cfg), "--out", str(tmp_path / "r")]) == 2
    assert msg in capsys.readouterr().err
