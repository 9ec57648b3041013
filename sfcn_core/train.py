"""Training an SFCN on a labelled dataset folder (`sfcn train`), on one process or several (torchrun).

`train(config)` runs the `train_config.TrainConfig`: the shapes, label space and prepared samples come from
`train_data`, each epoch is one pass of `train_loop.run_steps` (one mesh per step, Adam at lr 1e-3, betas
0.9/0.999, AdamW where ``weight_decay`` > 0, the rate of `train_config.epoch_lr`), and the files in ``out``
(rank 0 only) are `checkpoints`'. Inputs are standardised per channel with the training set's mean and std
(stored in the network's buffers and the metadata). The validation part chooses the best checkpoint; the
held-out fold, when given, is evaluated each epoch as ``test_accuracy`` for the record only. With
``val_fraction=0`` there is no validation and model.safetensors is the last epoch.

Reproducibility: ``seed`` fixes the folds and the validation split; the network is initialised from
``torch.manual_seed(s)``, epoch e shuffles with ``numpy.random.default_rng([s, e])`` and seeds dropout with
`train_loop.seed_torch` (s, e, rank), where s is ``init_seed`` (default: ``seed``), so an epoch's result
depends only on the state at its start, and ``--resume`` continues exactly (same threads). Runs that differ
only in ``init_seed`` train on the same shapes: they are members of one ensemble (`pipeline` averages them).

Distributed (`distributed`): every step all ranks run one mesh each of their own shard and
DistributedDataParallel averages their gradients; a rank whose shard is shorter repeats shapes so all ranks
take the same number of steps. Validation is sharded too and summed. A rank that fails ends the job with an
error on every rank within the process group's timeout.
"""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import torch

from .checkpoints import STATE_VERSION, load_checkpoint, read_state, save_checkpoint
from .datasets import relative_name
from .distributed import PREPARE_TIMEOUT, Dist
from .features import channel_names
from .model import SFCN
from .prepare import PREPARE_VERSION
from .train_config import TrainConfig, TrainError, check_resume_settings, epoch_lr
from .train_data import category_index, label_adjacency, label_space, prepare_samples, select_shapes
from .train_loop import Progress, category_means, evaluate_samples, run_steps, seed_torch

# the entry point and what it takes and raises
__all__ = ["train", "TrainConfig", "TrainError"]


def train(config: TrainConfig) -> dict:
    """Run the training described by ``config``; returns {"model": path of model.safetensors, "epochs",
    "best": the best epoch's figures, "history": one record per epoch} (see module doc)."""
    config.check()
    if config.threads:
        torch.set_num_threads(int(config.threads))
    dist = Dist()
    progress = Progress(config.progress, dist.main)
    try:
        return _train(config, dist, progress)
    except Exception as exc:
        failure = dist.failure(exc)
        progress.emit("error", message=str(failure or exc))
        if failure is not None:
            raise failure from exc
        raise
    finally:
        dist.close()


def _train(config: TrainConfig, dist: Dist, progress: Progress) -> dict:
    out = Path(config.out)
    state = read_state(out, config.resume)
    if state is not None:
        check_resume_settings(config, state.get("settings", {}), out / "state.json")

    train_shapes, val_shapes, test_shapes = select_shapes(config)
    label_names, categories, colours = label_space(train_shapes + val_shapes + test_shapes)
    device = dist.device

    def log(i, n, name):
        progress.emit("prepare", done=i, total=n, shape=name)
        if progress.mode == "bar" and (i == n or i % 10 == 0):
            progress.message(f"prepared {i}/{n} shapes (rank {dist.rank})")

    # each rank prepares and keeps only its shard
    shard = lambda items: items[dist.rank::dist.world]  # noqa: E731
    train_samples = prepare_samples(shard(train_shapes), config, categories, label_names, device, log)
    val_samples = prepare_samples(shard(val_shapes), config, categories, label_names, device)
    test_samples = prepare_samples(shard(test_shapes), config, categories, label_names, device)
    if not train_samples:
        raise TrainError(f"{config.dataset}: fewer training shapes ({len(train_shapes)}) than processes ({dist.world})")
    # the shards take different times to prepare: the one long wait of the run
    dist.barrier(max(dist.timeout, PREPARE_TIMEOUT))
    shape_index = category_index(train_samples + val_samples, dist) if len(categories) > 1 else None
    adjacency = label_adjacency(train_samples + val_samples, dist)

    # per-channel standardisation over the training faces (variant 0) of all ranks
    c = train_samples[0].variants[0].features.shape[1]
    sums = torch.zeros(2 * c + 1, dtype=torch.float64)
    for s in train_samples:
        f = s.variants[0].features.double().cpu()
        sums[:c] += f.sum(0)
        sums[c:2 * c] += f.square().sum(0)
        sums[-1] += f.shape[0]
    dist.all_sum(sums)
    mean = sums[:c] / sums[-1]
    std = (sums[c:2 * c] / sums[-1] - mean.square()).clamp(min=0).sqrt()

    run_seed = config.seed if config.init_seed is None else config.init_seed
    torch.manual_seed(run_seed)
    net = SFCN(c, len(label_names), config.n_neighbours, width=config.width, sort_neighbours=config.sort,
               dropout=config.dropout)
    net.set_standardisation(mean.numpy(), std.numpy())
    net.to(device)
    if config.weight_decay > 0:
        optimizer = torch.optim.AdamW(net.parameters(), lr=config.lr, betas=(0.9, 0.999),
                                      weight_decay=config.weight_decay)
    else:
        optimizer = torch.optim.Adam(net.parameters(), lr=config.lr, betas=(0.9, 0.999))
    start_epoch, best, history, global_step = 0, None, [], 0
    if state is not None:
        load_checkpoint(out, state, net, optimizer)
        start_epoch, best, history, global_step = state["epoch"], state.get("best"), state["history"], state["step"]
    model = dist.wrap(net)  # steps run through it; evaluation and saving use ``net``
    area_weighted = config.loss == "area"
    steps_per_epoch = math.ceil(len(train_shapes) / dist.world)

    def metadata(epoch: int, validation: dict) -> dict:
        prep = config.prep_settings(0)
        return {
            "label_names": label_names,
            "label_colours": colours,
            "categories": categories,
            "input_channels": list(channel_names(prep.features)),
            "prep_settings": prep.to_dict(),
            "feature_settings": prep.features.to_dict(),
            "pyramid_settings": {"levels": config.levels, "n_neighbours": config.n_neighbours, "seed": 0},
            "work_faces": config.work_faces,
            "training": {
                **config.settings(),
                "epochs": config.epochs,
                "epoch": epoch,
                "command": config.command,
                "world_size": dist.world,
                "prepare_version": PREPARE_VERSION,  # the preparation the work meshes came from
                "optimizer": {"name": type(optimizer).__name__, "lr": config.lr, "betas": [0.9, 0.999],
                              "lr_schedule": config.lr_schedule, "weight_decay": config.weight_decay},
                "train_shapes": [relative_name(s.mesh_path, config.dataset) for s in train_shapes],
                "val_shapes": [relative_name(s.mesh_path, config.dataset) for s in val_shapes],
                "test_shapes": [relative_name(s.mesh_path, config.dataset) for s in test_shapes],
            },
            "validation": validation,
            **({"category_index": shape_index} if shape_index is not None else {}),
            "label_adjacency": adjacency,
        }

    val_cats = [s.category for s in val_shapes]
    test_cats = [s.category for s in test_shapes]
    for epoch in range(start_epoch, config.epochs):
        t_epoch = time.perf_counter()
        rng = np.random.default_rng([run_seed, epoch])
        seed_torch(run_seed, epoch, dist.rank)
        # the same draw on every rank, then each takes its part: ranks stay in step with any world size
        order = [int(i) for i in rng.permutation(len(train_shapes))]
        variant_choice = rng.integers(0, 1 << 30, size=len(train_shapes))
        mine = [i for i in order if i % dist.world == dist.rank]
        while len(mine) < steps_per_epoch:  # a shorter shard repeats its first shapes
            mine.append(mine[len(mine) % max(len(mine), 1)])
        steps = []
        for i in mine[:steps_per_epoch]:
            sample = train_samples[i // dist.world]
            steps.append((sample, int(variant_choice[i]) % len(sample.variants)))
        for group in optimizer.param_groups:
            group["lr"] = epoch_lr(config, epoch)
        net.train()
        progress.start_epoch(epoch + 1, steps_per_epoch)

        def on_step(loss: float, correct: float, area: float, epoch: int = epoch) -> None:
            nonlocal global_step
            global_step += 1
            progress.step(epoch=epoch + 1, step=global_step, loss=loss,
                          train_accuracy=correct / area if area > 0 else None, val_accuracy=None)

        loss_sum, correct_sum, area_sum = run_steps(model, optimizer, steps, area_weighted, device, on_step)
        totals = dist.all_sum(torch.tensor([loss_sum, correct_sum, area_sum, float(steps_per_epoch)],
                                           dtype=torch.float64))
        train_loss = float(totals[0] / totals[3])
        train_acc = float(totals[1] / totals[2]) if totals[2] > 0 else None
        val_mean, val_per = _sharded_eval(net, val_samples, len(val_shapes), val_cats, dist, device)
        test_mean, test_per = _sharded_eval(net, test_samples, len(test_shapes), test_cats, dist, device)
        seconds = time.perf_counter() - t_epoch
        record = {"epoch": epoch + 1, "step": global_step, "loss": train_loss, "train_accuracy": train_acc,
                  "val_accuracy": val_mean, "val_categories": val_per, "test_accuracy": test_mean,
                  "test_categories": test_per, "epoch_seconds": round(seconds, 3)}
        history.append(record)
        improved = val_mean is not None and (best is None or val_mean > best["val_accuracy"])
        if val_mean is None or improved:
            best = {"epoch": epoch + 1, "val_accuracy": val_mean, "val_categories": val_per,
                    "test_accuracy": test_mean, "test_categories": test_per}
        if dist.main:
            validation = {"accuracy": val_mean, "categories": val_per, "test_accuracy": test_mean,
                          "test_categories": test_per, "epoch": epoch + 1,
                          "metric": "area-weighted face accuracy on the work mesh, mean over categories"}
            state = {"version": STATE_VERSION, "epoch": epoch + 1, "step": global_step, "best": best,
                     "history": history, "settings": config.settings(), "epochs": config.epochs}
            save_checkpoint(out, net, optimizer, metadata(epoch + 1, validation), state,
                            best=val_mean is None or improved, half=config.half)
        dist.barrier()
        progress.end_epoch(epoch=epoch + 1, step=global_step, loss=train_loss, train_accuracy=train_acc,
                           val_accuracy=val_mean, test_accuracy=test_mean, epoch_seconds=round(seconds, 3))
    final = {"model": str(out / "model.safetensors"), "epochs": config.epochs, "best": best,
             "history": history}
    progress.emit("done", epoch=config.epochs, step=global_step, loss=history[-1]["loss"] if history else None,
                  train_accuracy=history[-1]["train_accuracy"] if history else None,
                  val_accuracy=best["val_accuracy"] if best else None, model=final["model"])
    return final


def _sharded_eval(net, samples, n_total: int, cats: list[str], dist: Dist, device):
    """Per-shape accuracies of this rank's shard summed over ranks, then per-category means."""
    if n_total == 0:
        return None, {}
    acc = torch.zeros(n_total, dtype=torch.float64)
    mine = evaluate_samples(net, samples, device)
    for j, a in enumerate(mine):
        acc[dist.rank + j * dist.world] = a
    dist.all_sum(acc)
    return category_means(cats, acc.tolist())


