"""The training loop: contrastive training of a world model with best-epoch selection (``cswm.md`` §8).

One visible function, :func:`train`. Per epoch: shuffled mini-batches (``drop_last=False``), one fresh
permutation of the batch for the negatives, Adam. The epoch score is ``sum(batch losses) / N`` as in the
paper's code; after every epoch that beats the best score the weights are kept, and the best weights are the
run's final model. Every epoch ends with a checkpoint, so ``--resume`` continues an interrupted run from the
last finished epoch with identical RNG streams.

``cfg.model_kind`` picks the data and the model: ``cswm`` (grid worlds, Atari: :class:`TransitionSet`,
:class:`WorldModel`) or ``fwm`` (pick and place: :class:`PickPlaceTransitions`, :class:`FactoredWorldModel`);
the loop and the loss are the same.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file
from tqdm import tqdm

from actionbind.config import TrainConfig, to_dict
from actionbind.data.datasets import TransitionSet
from actionbind.data.hdf5 import load_episodes
from actionbind.data.pickplace_sets import PickPlaceTransitions
from actionbind.errors import ActionbindError
from actionbind.models.loss import contrastive_loss
from actionbind.models.fused import engages, resolve_kernels, set_kernels
from actionbind.precision import autocast, resolve_device, resolve_precision, tune_cpu_allocator
from actionbind import runs


def check_data_fits(cfg: TrainConfig, channels: int, action_dim: int, image_size: int, source: str) -> None:
    m = cfg.model
    if channels != m.in_channels:
        raise ActionbindError(f"{source}: observations have {channels} channels but model.in_channels is "
                              f"{m.in_channels}")
    if action_dim != m.action_dim:
        raise ActionbindError(f"{source}: actions encoded as {cfg.action_encoding!r} have {action_dim} dims but "
                              f"model.action_dim is {m.action_dim}")
    if image_size != m.image_size:
        raise ActionbindError(f"{source}: frames are {image_size} px but model.image_size is {m.image_size}")


def check_pickplace_fits(cfg: TrainConfig, channels: int, num_slots: int, source: str) -> None:
    f = cfg.fwm
    if channels != f.in_channels:
        raise ActionbindError(f"{source}: object crops have {channels} channels but fwm.in_channels is {f.in_channels}")
    if num_slots != f.num_slots:
        raise ActionbindError(f"{source}: states hold {num_slots} objects but fwm.num_slots is {f.num_slots}")


def seed_everything(seed: int) -> None:
    torch.manual_seed(seed)
    np.random.seed(seed)
    if torch.cuda.is_available():
        torch.cuda.manual_seed_all(seed)


def train(cfg: TrainConfig, preset: str = "", resume: str | Path | None = None, progress: bool = True,
          stop_after_epoch: int | None = None, deadline: float | None = None) -> Path:
    """Train a world model; returns the run folder. ``resume`` continues the run in that folder.

    Time boxes, both leaving the run resumable: ``stop_after_epoch`` ends this call after that many epochs
    have finished in total; ``deadline`` (a ``time.time()`` value) ends it after the first epoch whose
    successor, taking as long as it did, would end past the deadline.
    """
    # -- run folder and config -----------------------------------------------------------------------
    if resume is not None:
        run_dir = Path(resume)
        cfg, preset = runs.load_config(run_dir)
    else:
        run_dir = runs.new_run_dir(cfg, preset)
        runs.save_config(run_dir, cfg, preset)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    device = resolve_device(cfg.device)
    precision = resolve_precision(cfg.precision, device)
    allocator = tune_cpu_allocator() if device.type == "cpu" else "default"

    # -- data ----------------------------------------------------------------------------------------
    if cfg.model_kind == "fwm":
        data = PickPlaceTransitions.from_file(cfg.train_data, device, cfg.fwm.action_type_bit,
                                              cfg.max_train_episodes or None)
        check_pickplace_fits(cfg, data.channels, data.num_slots, cfg.train_data)
    else:
        episodes = load_episodes(cfg.train_data, cfg.max_train_episodes or None)
        data = TransitionSet(episodes, cfg.action_encoding, device)
        check_data_fits(cfg, data.channels, data.action_dim, episodes.frames.shape[-2], cfg.train_data)
        del episodes
    N = len(data)
    raw = cfg.model_kind == "cswm"   # grid/Atari encoders take the uint8 frames themselves

    # -- model, optimiser, RNG -----------------------------------------------------------------------
    seed_everything(cfg.seed)
    model = runs.build_model(cfg).to(device)
    # auto: compile only where some kernel would engage (no compiler probe for small batches)
    m = cfg.model
    wanted = cfg.kernels if cfg.kernels != "auto" or engages(cfg.batch_size, m.num_slots, m.encoder == "small") \
        else "eager"
    kernels = resolve_kernels(wanted, device) if cfg.model_kind == "cswm" else "eager"
    set_kernels(model, kernels)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, betas=(0.9, 0.999), eps=1e-8, fused=True)
    scaler = torch.amp.GradScaler("cuda", enabled=precision == "fp16")
    shuffle = torch.Generator().manual_seed(cfg.seed)
    negatives = np.random.default_rng(cfg.seed)
    start_epoch, best_score, step = 0, math.inf, 0
    state_path = run_dir / "trainer_state.pt"
    if resume is not None and state_path.exists():
        st = torch.load(state_path, map_location="cpu", weights_only=False)
        model.load_state_dict(load_file(str(run_dir / "last.safetensors")))
        opt.load_state_dict(st["optimizer"])
        shuffle.set_state(st["shuffle_rng"])
        negatives.bit_generator.state = st["negatives_rng"]
        torch.set_rng_state(st["torch_rng"])
        start_epoch, best_score, step = st["epoch"] + 1, st["best_score"], st["step"]
    if start_epoch >= cfg.epochs:
        return run_dir
    best_state = (load_file(str(run_dir / "model.safetensors")) if start_epoch > 0
                  else {k: v.detach().clone() for k, v in model.state_dict().items()})
    meta = runs.run_metadata(device=str(device), precision=precision, allocator=allocator, kernels=kernels,
                             preset=preset,
                             transitions=N, parameters=sum(p.numel() for p in model.parameters()), resumed_at_epoch=start_epoch)
    meta_path = run_dir / "metadata.json"
    if start_epoch > 0 and meta_path.exists():  # keep the first start's metadata, list the resumes
        first = json.loads(meta_path.read_text())
        first.setdefault("resumes", []).append(meta)
        meta = first
    runs.atomic_write_text(meta_path, json.dumps(meta, indent=2))

    from torch.utils.tensorboard import SummaryWriter
    tb = SummaryWriter(str(run_dir / "tb"))
    if start_epoch == 0:
        tb.add_text("config", "```\n" + json.dumps(to_dict(cfg), indent=2) + "\n```")

    # -- loop ----------------------------------------------------------------------------------------
    batches = math.ceil(N / cfg.batch_size)
    bar = tqdm(total=(cfg.epochs - start_epoch) * batches, desc=run_dir.name, unit="step", disable=not progress)
    for epoch in range(start_epoch, cfg.epochs):
        model.train()
        t0 = time.perf_counter()
        order = torch.randperm(N, generator=shuffle).to(device)
        total = torch.zeros((), dtype=torch.float64, device=device)
        for b in range(batches):
            idx = order[b * cfg.batch_size:(b + 1) * cfg.batch_size]
            obs, action, next_obs = data.batch(idx, raw=True) if raw else data.batch(idx)
            perm = torch.from_numpy(negatives.permutation(len(idx))).to(device)
            with autocast(device, precision):
                loss, parts = contrastive_loss(model, obs, action, next_obs, perm, sigma=cfg.sigma,
                                               hinge=cfg.hinge, mode=cfg.hinge_mode,
                                               joint=cfg.encode_passes == "joint")
            if not torch.isfinite(loss):
                raise ActionbindError(f"non-finite loss ({loss.item()}) at epoch {epoch} step {step} of "
                                      f"{run_dir}: lower --lr or use --precision fp32")
            opt.zero_grad(set_to_none=True)
            scaler.scale(loss).backward()
            scaler.step(opt)
            scaler.update()
            total += loss.detach()
            step += 1
            if step % cfg.log_every == 0:
                for k, v in parts.items():
                    tb.add_scalar(f"train/{k}", v.item(), step)
                bar.set_postfix(epoch=epoch, loss=f"{parts['loss'].item():.4f}")
            bar.update(1)
        score = total.item() / N
        seconds = time.perf_counter() - t0
        improved = score < best_score
        if improved or not cfg.select_best:
            best_score = min(best_score, score)
            best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
        # -- checkpoint (weights first, trainer state last: a state file always has its weights) ------
        runs.save_weights(model.state_dict(), run_dir / "last.safetensors")
        runs.save_weights(best_state, run_dir / "model.safetensors")
        runs.save_torch({"optimizer": opt.state_dict(), "shuffle_rng": shuffle.get_state(),
                         "negatives_rng": negatives.bit_generator.state, "torch_rng": torch.get_rng_state(),
                         "epoch": epoch, "best_score": best_score, "step": step}, state_path)
        # "loss" is the paper code's selection score, sum(batch losses) / N; mean_batch_loss is readable.
        record = {"epoch": epoch, "step": step, "loss": score, "mean_batch_loss": total.item() / batches,
                  "best_loss": best_score, "improved": improved,
                  "seconds": seconds, "transitions_per_s": N / seconds}
        runs.append_jsonl(run_dir / "metrics.jsonl", record)
        tb.add_scalar("epoch/loss", total.item() / batches, epoch)
        tb.add_scalar("epoch/seconds", seconds, epoch)
        tb.flush()
        if stop_after_epoch is not None and epoch + 1 >= stop_after_epoch:
            break
        if deadline is not None and time.time() + seconds > deadline:
            break
    bar.close()
    tb.close()
    return run_dir
