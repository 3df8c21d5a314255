"""End-to-end trainer tests on a tiny synthetic dataset store (seconds each, CPU).

The store is written directly through the dataset writer (``facts.datasets.store``): 14 takes
whose mouth controls follow a piecewise-constant viseme sequence (so the viseme classifier
can learn them) and whose other controls carry a per-emotion offset (so styles are visible).
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
from pathlib import Path

import numpy as np
import pytest
import torch

from facts.datasets.store import FRAMES, VISEME_FILE, NpyAppender, TakeTable, open_dataset, split_counts, write_store
from facts.datasets.window_index import window_starts
from facts.phonemes.visemes import N_VISEMES, VISEMES
from facts.render.plots import read_training_log
from facts.toolkit.errors import FactsError
from facts.train.checkpoint import build_model, load_checkpoint
from facts.train.config import load_config
from facts.train.run_dir import RunDir
from facts.train.train_stargan import StarGANTrainer
from facts.train.train_style import StyleTrainer
from facts.train.train_viseme import VisemeTrainer
from facts.train.trainer import Env

os.environ.setdefault("FACTS_NO_PROGRESS", "1")

CONTROLS = ("jawOpen", "mouthClose", "mouthFunnel", "mouthSmileLeft", "browInnerUp", "eyeSquintLeft")
EMOTIONS = ("happy", "neutral", "sad")
USED_VISEMES = [VISEMES.index(v) for v in ("sil", "p", "a", "u", "i", "f")]
CPU = Env(device=torch.device("cpu"))


def write_synthetic_store(out: Path, n_takes: int = 14, frames: int = 150, seed: int = 0) -> Path:
    """A small dataset store whose visemes and styles are learnable from the controls."""
    rng = np.random.default_rng(seed)
    shapes = rng.normal(0.0, 1.0, (N_VISEMES, 3)).astype(np.float32)
    offsets = {"happy": (0.8, -0.4, 0.6), "neutral": (0.0, 0.0, 0.0), "sad": (-0.7, 0.7, -0.3)}
    out.mkdir(parents=True)
    fr, vi = NpyAppender(out / FRAMES, len(CONTROLS)), NpyAppender(out / VISEME_FILE, N_VISEMES)
    styles, splits, lengths = [], [], []
    train_rows = []
    for k in range(n_takes):
        emotion = EMOTIONS[k % 3]
        labels = np.empty(frames, np.int64)
        t = 0
        while t < frames:
            n = int(rng.integers(4, 12))
            labels[t : t + n] = USED_VISEMES[int(rng.integers(len(USED_VISEMES)))]
            t += n
        mouth = shapes[labels]
        mouth = (mouth + np.roll(mouth, 1, 0) + np.roll(mouth, -1, 0)) / 3.0
        rest = np.tile(np.asarray(offsets[emotion], np.float32), (frames, 1))
        x = np.concatenate([mouth, rest], 1) + rng.normal(0, 0.1, (frames, len(CONTROLS)))
        x[:, 3] += 0.5 * offsets[emotion][0]  # a smile on the mouth too: style shows there
        v = np.full((frames, N_VISEMES), 0.01 / (N_VISEMES - 1), np.float32)
        v[np.arange(frames), labels] = 0.99
        fr.append(x.astype(np.float32))
        vi.append(v)
        split = "val" if k >= n_takes - 3 else "train"
        if split == "train":
            train_rows.append(x)
        styles.append([EMOTIONS.index(emotion)])
        splits.append(split)
        lengths.append(frames)
    fr.close()
    vi.close()
    lengths_a = np.asarray(lengths, np.int64)
    takes = TakeTable(
        take=tuple(f"take{k:02d}" for k in range(n_takes)),
        offset=np.concatenate([[0], np.cumsum(lengths_a)[:-1]]).astype(np.int64),
        length=lengths_a,
        styles=np.asarray(styles, np.int64),
        split=tuple(splits),
        sentence=tuple([None] * n_takes),
        pair_group=tuple([None] * n_takes),
        has_visemes=np.ones(n_takes, bool),
    )
    windows = {}
    for split in ("train", "val", "test"):
        rows = takes.in_split(split)
        windows[split] = window_starts(takes.offset[rows], takes.length[rows], 30, 2)[0]
    train = np.concatenate(train_rows)
    meta = {
        "rig": "arkit",
        "control_names": list(CONTROLS),
        "fps": 60.0,
        "window": 30,
        "stride": 2,
        "frames": int(lengths_a.sum()),
        "visemes": list(VISEMES),
        "style_axes": [{"name": "emotion", "labels": list(EMOTIONS)}],
        "n_style_codes": 3,
        "normalisation": {
            "mean": train.mean(0).tolist(), "std": np.maximum(train.std(0), 1e-3).tolist(),
            "min": train.min(0).tolist(), "max": train.max(0).tolist(),
        },
        "splits": split_counts(takes, windows, 60.0),
    }
    write_store(out, meta, takes, windows)
    return out


@contextlib.contextmanager
def single_thread():
    """Tiny networks run fastest on one thread (and do not fight other test processes)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    with single_thread():
        yield


@pytest.fixture(scope="session")
def store(tmp_path_factory):
    return open_dataset(write_synthetic_store(tmp_path_factory.mktemp("ds") / "ds"))


TINY = ["net.hidden=24", "net.enc_blocks=1", "net.dec_blocks=1", "net.dropout=0.1", "batch_size=16",
        "log.every=5", "val.max_windows=64", "val.batch_size=64", "log.tensorboard=false"]


@pytest.fixture(scope="session")
def viseme_ckpt(store, tmp_path_factory):
    run = tmp_path_factory.mktemp("runs") / "v"
    cfg = load_config(None, TINY + ["steps=150", "optim.lr=3e-3", "val.every=150", "ckpt.every=150"])
    with single_thread():
        VisemeTrainer(cfg, store, run, CPU).fit()
    return run


def test_viseme_classifier_beats_chance(viseme_ckpt):
    rows = [r for r in read_training_log(viseme_ckpt / "metrics.jsonl") if r["phase"] == "val"]
    acc = rows[-1]["frame_acc"]
    # Six visemes occur; the most frequent class is ~1/6 of frames.
    assert acc > 0.6, rows[-1]
    assert rows[-1]["bilabial_recall"] > 0.3
    train = [r["loss"] for r in read_training_log(viseme_ckpt / "metrics.jsonl") if r["phase"] == "train"]
    assert train[-1] < train[0]


@pytest.fixture(scope="session")
def corpus_store(tmp_path_factory):
    """The real pipeline: synthetic corpus -> facts align (TextGrid phones) -> dataset build."""
    from facts.cli import main
    from facts.datasets.build import BuildOptions, build_dataset
    from facts.synth.corpus import build_corpus

    root = tmp_path_factory.mktemp("corpus")
    manifest = build_corpus(root / "corpus", actors=2, sentences=3, seed=0, workers=1)
    assert main(["align", "--manifest", str(manifest), "--source", "textgrid", "--workers", "1"]) == 0
    build_dataset(manifest, root / "ds", BuildOptions(val=0.2, stride=2))
    return open_dataset(root / "ds")


def test_viseme_classifier_on_synthetic_corpus(corpus_store, tmp_path):
    st = corpus_store
    labels = np.concatenate([st.visemes[st.takes.offset[r] : st.takes.offset[r] + st.takes.length[r]].argmax(1)
                             for r in st.takes.in_split("val")])
    majority = np.bincount(labels, minlength=N_VISEMES).max() / len(labels)
    cfg = load_config(None, TINY + ["net.hidden=32", "steps=120", "optim.lr=3e-3", "val.every=120",
                                    "val.max_windows=256"])
    VisemeTrainer(cfg, st, tmp_path / "v", CPU).fit()
    val = [r for r in read_training_log(tmp_path / "v" / "metrics.jsonl") if r["phase"] == "val"][-1]
    assert val["frame_acc"] > max(0.5, 2.5 * majority), (val, majority)
    assert val["bilabial_recall"] > 0.5


def test_run_directory_contents(viseme_ckpt, store):
    run = RunDir(viseme_ckpt)
    assert run.config.is_file() and run.final.is_file() and run.best.is_file()
    assert load_config(run.config).net.hidden == 24
    ckpt = load_checkpoint(run.final)
    assert ckpt.kind == "viseme" and ckpt.step == 150
    assert ckpt.data.controls == CONTROLS
    np.testing.assert_array_equal(ckpt.data.minimum, store.min)
    assert ckpt.data.fingerprint == store.fingerprint
    assert "frame_acc" in ckpt.metrics
    v = build_model(ckpt)
    logits, h = v(torch.zeros(2, 45, len(CONTROLS)))
    assert logits.shape == (2, 45, N_VISEMES) and h.shape == (1, 2, 24)


def test_style_classifier_learns_emotion(store, tmp_path):
    cfg = load_config(None, TINY + ["steps=60", "optim.lr=3e-3", "val.every=60"])
    StyleTrainer(cfg, store, tmp_path / "e", CPU).fit()
    val = [r for r in read_training_log(tmp_path / "e" / "metrics.jsonl") if r["phase"] == "val"][-1]
    assert val["acc"] > 0.9 and val["acc_emotion"] == val["acc"]


def _stargan_cfg(viseme_run: Path, extra: list[str]):
    return load_config(None, TINY + [f"viseme_checkpoint={viseme_run / 'final.safetensors'}",
                                     "gan.n_critic=2", "optim.decay_start=1.0"] + extra)


def test_stargan_trains_and_validates(store, viseme_ckpt, tmp_path):
    cfg = _stargan_cfg(viseme_ckpt, ["steps=20", "val.every=10", "ckpt.every=10", "gan.ema_decay=0.9",
                                    "gan.gp_gru=unrolled"])
    trainer = StarGANTrainer(cfg, store, tmp_path / "g", CPU)
    assert trainer.gp_mode == "unrolled"
    final = trainer.fit()
    rows = read_training_log(tmp_path / "g" / "metrics.jsonl")
    train = [r for r in rows if r["phase"] == "train"]
    val = [r for r in rows if r["phase"] == "val"]
    for key in ("d_adv", "d_gp", "d_cls", "g_adv", "g_cls", "g_cyc", "g_mouth"):
        assert all(np.isfinite(r[key]) for r in train), key
    for key in ("viseme_agreement", "d_style_acc", "cycle", "jitter_ratio", "score"):
        assert key in val[-1] and np.isfinite(val[-1][key]), key
    ckpt = load_checkpoint(final)
    assert set(ckpt.specs) == {"generator", "discriminator", "generator_ema"}
    assert ckpt.default_part() == "generator_ema"
    g = build_model(ckpt)
    x = torch.randn(3, 17, len(CONTROLS))
    y, _ = g(x, torch.eye(3))
    assert y.shape == x.shape


def test_stargan_cosine_mouth_loss_and_style_measure(store, tmp_path):
    style_run = tmp_path / "e"
    StyleTrainer(load_config(None, TINY + ["steps=30", "optim.lr=3e-3"]), store, style_run, CPU).fit()
    cfg = load_config(None, TINY + ["steps=4", "gan.n_critic=2", "loss.mouth=cosine",
                                    f"style_checkpoint={style_run / 'final.safetensors'}"])
    trainer = StarGANTrainer(cfg, store, tmp_path / "g", CPU)
    assert trainer.mouth == [0, 1, 2, 3]
    trainer.fit()
    rows = read_training_log(tmp_path / "g" / "metrics.jsonl")
    assert rows[-2]["g_mouth"] > 0 and "style_acc" in rows[-1] and "viseme_agreement" not in rows[-1]


def test_stargan_needs_viseme_checkpoint(store, tmp_path):
    cfg = load_config(None, TINY + ["steps=2"])
    with pytest.raises(FactsError, match="viseme_checkpoint"):
        StarGANTrainer(cfg, store, tmp_path / "g", CPU)


def test_stargan_refuses_wrong_checkpoint_kind(store, tmp_path):
    style_run = tmp_path / "e"
    StyleTrainer(load_config(None, TINY + ["steps=2"]), store, style_run, CPU).fit()
    cfg = load_config(None, TINY + ["steps=2", f"viseme_checkpoint={style_run / 'final.safetensors'}"])
    with pytest.raises(FactsError, match="must be a viseme checkpoint"):
        StarGANTrainer(cfg, store, tmp_path / "g", CPU)


def _weights(trainer) -> dict[str, torch.Tensor]:
    return {f"{n}.{k}": v.clone() for n, m in trainer.checkpoint_parts().items() for k, v in m.state_dict().items()}


@pytest.mark.parametrize("option", [[], ["gan.critic_reverse=0.5"]], ids=["plain", "critic_reverse"])
def test_resume_is_exact(store, viseme_ckpt, tmp_path, option):
    extra = ["val.every=3", "ckpt.every=100", "gan.ema_decay=0.8", "gan.n_critic=3"] + option
    straight = StarGANTrainer(_stargan_cfg(viseme_ckpt, extra + ["steps=10"]), store, tmp_path / "a", CPU)
    straight.fit()
    first = StarGANTrainer(_stargan_cfg(viseme_ckpt, extra + ["steps=5"]), store, tmp_path / "b", CPU)
    first.fit()
    second = StarGANTrainer(_stargan_cfg(viseme_ckpt, extra + ["steps=10"]), store, tmp_path / "b", CPU)
    second.resume()
    assert second.step == 5
    second.fit()
    a, b = _weights(straight), _weights(second)
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0, msg=k)
    # And the runs did move: not equal to a fresh initialisation.
    fresh = _weights(StarGANTrainer(_stargan_cfg(viseme_ckpt, extra + ["steps=10"]), store, tmp_path / "c", CPU))
    assert any(not torch.equal(a[k], fresh[k]) for k in a)


def test_keep_last_prunes(store, tmp_path):
    cfg = load_config(None, TINY + ["steps=8", "ckpt.every=2", "ckpt.keep_last=2", "val.every=100"])
    StyleTrainer(cfg, store, tmp_path / "e", CPU).fit()
    assert RunDir(tmp_path / "e").steps() == [6, 8]


class _InterruptAt(StyleTrainer):
    """Sends itself Ctrl-C during step ``at`` (0-based)."""

    at = 2

    def train_step(self, step):
        out = super().train_step(step)
        if step == self.at:
            os.kill(os.getpid(), signal.SIGINT)
        return out


def test_ctrl_c_finishes_the_step_and_saves(store, tmp_path):
    cfg = load_config(None, TINY + ["steps=10", "ckpt.every=100", "val.every=100"])
    with pytest.raises(KeyboardInterrupt):
        _InterruptAt(cfg, store, tmp_path / "e", CPU).fit()
    assert RunDir(tmp_path / "e").steps() == [3]
    resumed = StyleTrainer(cfg, store, tmp_path / "e", CPU)
    resumed.resume()
    assert resumed.step == 3


def test_cli_train_and_resume(store, tmp_path, capsys):
    from facts.cli import main

    run = tmp_path / "cli"
    args = ["train", "style-classifier", "--data", str(store.path), "--run", str(run), *TINY, "steps=4", "device=cpu"]
    assert main(args) == 0
    assert main(args) == 1  # a run with checkpoints needs --resume
    assert "already holds checkpoints" in capsys.readouterr().err
    assert main(["train", "style-classifier", "--data", str(store.path), "--run", str(run), "--resume", "steps=6"]) == 0
    assert load_checkpoint(run / "final.safetensors").step == 6
    assert main(["train", "viseme", "--data", str(store.path), "--run", str(tmp_path / "x"), "optim.lrr=1"]) == 1
    assert "optim.lrr" in capsys.readouterr().err
    saved = (run / "config.toml").read_text()
    assert "steps = 6" in saved
    header = json.loads(json.dumps(load_checkpoint(run / "final.safetensors").config))
    assert header["steps"] == 6


def test_device_choice():
    from facts.train.trainer import resolve_device

    expected = "cuda" if torch.cuda.is_available() else ("mps" if torch.backends.mps.is_available() else "cpu")
    assert resolve_device("auto").type == expected
    assert resolve_device("cpu") == torch.device("cpu")
    with pytest.raises(FactsError, match="not a device"):
        resolve_device("gpu0")
    if not torch.cuda.is_available():
        with pytest.raises(FactsError, match="no CUDA device"):
            resolve_device("cuda:1")


def test_resume_from_an_older_checkpoint_relogs_without_duplicates(store, tmp_path):
    cfg = load_config(None, TINY + ["steps=6", "ckpt.every=2", "ckpt.keep_last=5", "log.every=1", "val.every=100"])
    StyleTrainer(cfg, store, tmp_path / "e", CPU).fit()
    again = StyleTrainer(cfg, store, tmp_path / "e", CPU)
    again.resume(RunDir(tmp_path / "e").ckpt_path(4))
    assert again.step == 4
    again.fit()
    steps = [r["step"] for r in read_training_log(tmp_path / "e" / "metrics.jsonl") if r["phase"] == "train"]
    assert steps == [1, 2, 3, 4, 5, 6]
    done = StyleTrainer(cfg, store, tmp_path / "e", CPU)
    done.resume()
    with pytest.raises(FactsError, match="already at step 6 of 6"):
        done.fit()


def test_classifier_from_other_statistics_is_renormalised(store, viseme_ckpt):
    from types import SimpleNamespace

    from facts.train.train_stargan import Renormalised, load_classifier

    path = viseme_ckpt / "final.safetensors"
    same = load_classifier(str(path), "viseme", store, torch.device("cpu"), "viseme_checkpoint")
    assert not isinstance(same, Renormalised) and not same.training
    assert same.trunk.gru.rnn.training  # cuDNN backward through V needs it; same maths
    other = SimpleNamespace(control_names=store.control_names, path="other", style_axes=store.style_axes,
                            mean=store.mean + 0.5, std=store.std * 2.0)
    bridged = load_classifier(str(path), "viseme", other, torch.device("cpu"), "viseme_checkpoint")
    assert isinstance(bridged, Renormalised)
    x_other = torch.randn(2, 30, len(CONTROLS))
    raw = x_other * torch.as_tensor(other.std) + torch.as_tensor(other.mean)
    x_own = (raw - torch.as_tensor(store.mean)) / torch.as_tensor(store.std)
    torch.testing.assert_close(bridged(x_other)[0], same(x_own)[0], atol=1e-4, rtol=1e-4)
    wrong = SimpleNamespace(**{**vars(other), "control_names": CONTROLS[::-1]})
    with pytest.raises(FactsError, match="controls differ"):
        load_classifier(str(path), "viseme", wrong, torch.device("cpu"), "viseme_checkpoint")


def test_stargan_bf16_autocast_on_cpu(store, viseme_ckpt, tmp_path):
    """precision=bf16 runs the first-order passes in bf16 on the CPU; the penalty stays fp32."""
    from facts.train.trainer import setup_env

    cfg = _stargan_cfg(viseme_ckpt, ["steps=4", "precision=bf16", "device=cpu"])
    env = setup_env(cfg)
    assert env.amp and env.device.type == "cpu"
    trainer = StarGANTrainer(cfg, store, tmp_path / "g", env)
    seen = []
    d = trainer.nets["discriminator"]
    hook = d.critic.register_forward_hook(lambda m, i, o: seen.append(o.dtype))
    for step in range(2):
        metrics = trainer.train_step(step)
    hook.remove()
    # n_critic 2: (real/fake pass, penalty pass) twice, then the G step's pass.
    bf, fp = torch.bfloat16, torch.float32
    assert seen == [bf, fp, bf, fp, bf]
    assert all(torch.isfinite(v).all() for v in metrics.values())
    assert all(p.dtype == torch.float32 for p in d.parameters())


def test_critic_reverse_shows_the_critic_windows_reversed_alike(store, viseme_ckpt, tmp_path):
    x = torch.arange(2 * 5 * 3, dtype=torch.float32).reshape(2, 5, 3)
    always = StarGANTrainer(_stargan_cfg(viseme_ckpt, ["steps=2", "gan.critic_reverse=1"]), store, tmp_path / "a", CPU)
    real, fake = always._critic_view(x, x + 1.0)
    assert torch.equal(real, x.flip(1)) and torch.equal(fake, x.flip(1) + 1.0)
    never = StarGANTrainer(_stargan_cfg(viseme_ckpt, ["steps=2"]), store, tmp_path / "b", CPU)
    assert never._critic_view(x)[0] is x
    half = StarGANTrainer(_stargan_cfg(viseme_ckpt, ["steps=2", "gan.critic_reverse=0.5"]), store, tmp_path / "c", CPU)
    many = torch.randn(400, 4, 2)
    real, fake = half._critic_view(many, -many)
    flipped = (real != many).flatten(1).any(1)
    assert 150 < int(flipped.sum()) < 250  # drawn per window
    assert torch.equal(fake, -real)  # the generated window reversed with its real one


def test_critic_reverse_trains_another_critic(store, viseme_ckpt, tmp_path):
    extra = ["val.every=100", "ckpt.every=100", "steps=8"]
    cfg = _stargan_cfg(viseme_ckpt, extra + ["gan.critic_reverse=0.5"])
    reversing = StarGANTrainer(cfg, store, tmp_path / "a", CPU)
    reversing.fit()
    plain = StarGANTrainer(_stargan_cfg(viseme_ckpt, extra), store, tmp_path / "b", CPU)
    plain.fit()
    a, b = _weights(reversing), _weights(plain)
    assert any(not torch.equal(a[k], b[k]) for k in a if k.startswith("discriminator"))


def test_a_run_continues_with_critic_reverse_turned_on(store, viseme_ckpt, tmp_path):
    extra = ["val.every=100", "ckpt.every=100"]
    StarGANTrainer(_stargan_cfg(viseme_ckpt, extra + ["steps=4"]), store, tmp_path / "g", CPU).fit()
    more = StarGANTrainer(_stargan_cfg(viseme_ckpt, extra + ["steps=8", "gan.critic_reverse=0.5"]), store,
                          tmp_path / "g", CPU)
    more.resume()
    assert more.step == 4
    more.fit()
    assert more.step == 8


def test_critic_reverse_must_be_a_probability():
    with pytest.raises(FactsError, match="gan.critic_reverse"):
        load_config(None, ["gan.critic_reverse=1.5"])
