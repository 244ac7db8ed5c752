"""Stage 1b commands, the surrogates: `train-de`, `train-gp`, `tune`, `experiment1`, `bench surrogate`."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..common import emit_json, log, progress
from ..physics.commands import model_arg
from ..physics.rotor_model import load_model

__all__ = ["add_commands", "add_bench_args", "BENCHMARKS", "run_bench", "data_args"]

BENCHMARKS = {"surrogate": "DE vs GP"}


def _ints(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(v) for v in text.split(","))
    except ValueError as err:
        raise ValueError(f"expected comma-separated integers, got {text!r}") from err


def _data_dir(args: argparse.Namespace) -> Path:
    return Path(args.data) if args.data else Path("data") / load_model(args.model).name


def _load(args: argparse.Namespace, which: str):
    from ..physics.dataset import load_dataset

    given = getattr(args, which, None)
    return load_dataset(Path(given) if given else _data_dir(args) / f"{which}_10k.npz")


def _de_settings(args: argparse.Namespace, **over):
    from .deep_ensemble_training import TrainSettings

    return TrainSettings(
        n_members=args.members,
        hidden=(args.width,) * args.layers,
        batch_size=args.batch or 256,
        max_epochs=args.max_epochs,
        patience=args.patience,
        min_delta=args.min_delta,
        linear_in_magnitude=getattr(args, "linear_in_magnitude", False),
        seed=args.seed,
        mode=getattr(args, "mode", "batched"),
        **over,
    )


def _gp_settings(args: argparse.Namespace, **over):
    from .gaussian_process import GPSettings

    limit = None if args.memory_limit_gib is None else int(args.memory_limit_gib * 2**30)
    return GPSettings(
        fit_points=args.gp_fit_points or None,
        fit_subset=args.gp_fit_subset,
        max_iter=args.gp_max_iter,
        seed=args.seed,
        memory_limit_bytes=limit,
        **over,
    )


def _cmd_train_de(args: argparse.Namespace) -> int:
    import torch

    from .deep_ensemble import save_ensemble
    from .deep_ensemble_training import train_ensemble
    from .evaluation import accuracy

    torch.set_num_threads(args.threads)
    train = _load(args, "train")
    bar, _ = progress(args.max_epochs, "DE epochs", "epoch")

    def on_epoch(epoch: int, active: int) -> None:
        bar.n = epoch
        bar.set_postfix(training=active, refresh=False)
        bar.refresh()

    model, rep = train_ensemble(train, _de_settings(args), progress=on_epoch)
    bar.close()
    result = {"architecture": model.architecture(), **{k: rep[k] for k in ("train_s", "best_epoch")}}
    if args.test:
        test = _load(args, "test")
        acc = accuracy(model.predict(test.X)[0], test, "test")
        model.metadata["test"] = {"dataset": test.meta.get("name"), **acc}
        result.update(acc)
    out = save_ensemble(model, args.out, model.metadata)
    emit_json({"out": str(out), **result})
    return 0


def _cmd_train_gp(args: argparse.Namespace) -> int:
    import torch

    from .evaluation import accuracy
    from .gaussian_process import save_gp, train_gp

    torch.set_num_threads(args.threads)
    train = _load(args, "train")
    bar, update = progress(train.Y.shape[1], "GP outputs", "output")
    gp, meta = train_gp(train, _gp_settings(args, jitter=args.jitter), progress=update)
    bar.close()
    out = save_gp(gp, args.out)
    result = {"out": str(out), "jitter": args.jitter, **{k: meta[k] for k in ("train_s", "n_fit_rows", "fits")}}
    if args.test:
        test = _load(args, "test")
        result.update(accuracy(gp.predict(test.X, var=False)[0], test, "test"))
    emit_json(result)
    return 0


def _cmd_tune(args: argparse.Namespace) -> int:
    import torch

    from .deep_ensemble_training import TrainSettings
    from .hyperparameter_search import Grid, run_search

    torch.set_num_threads(args.threads)
    grid = Grid(_ints(args.layers), _ints(args.widths), _ints(args.batches), _ints(args.members_grid))
    base = TrainSettings(
        max_epochs=args.max_epochs, patience=args.patience, min_delta=args.min_delta, seed=args.seed
    )  # architecture comes from the grid
    summary = run_search(_load(args, "train"), _load(args, "test"), args.results, grid, base, log=log)
    emit_json(summary)
    return 0


def _cmd_experiment1(args: argparse.Namespace) -> int:
    import torch

    from ..physics.dataset import load_dataset
    from .experiment import run_experiment

    torch.set_num_threads(args.threads)
    d = _data_dir(args)
    trains = {f"train_{s}": load_dataset(d / f"train_{s}.npz") for s in args.sizes.split(",")}
    test = load_dataset(d / "test_10k.npz")
    jitters = tuple(float(j) for j in args.jitters.split(","))
    de, gp = _de_settings(args), _gp_settings(args)
    res = run_experiment(trains, test, args.out, de, gp, args.repeats, jitters, args.gp_repeats, log)
    emit_json(res)
    return 0


def add_commands(sub) -> None:
    """Register `train-de`, `train-gp`, `tune` and `experiment1`."""
    t = sub.add_parser("train-de", help="train a deep ensemble; writes model.pt + model.json")
    surrogate_args(t)
    t.add_argument("--out", default="runs/de", help="output directory (default runs/de)")
    t.add_argument("--linear-in-magnitude", action="store_true", help="predict g(other inputs) x magnitude")
    t.add_argument("--mode", choices=["batched", "sequential"], default="batched", help="train members at once or not")
    t.set_defaults(func=_cmd_train_de)

    g = sub.add_parser("train-gp", help="train the exact GP baseline; writes gp.pt + gp.json")
    data_args(g)
    gp_args(g, tuned=False)
    g.add_argument("--jitter", type=float, default=0.1, help="noise variance on normalised outputs (default 0.1)")
    g.add_argument("--out", default="runs/gp", help="output directory (default runs/gp)")
    g.set_defaults(func=_cmd_train_gp)

    u = sub.add_parser("tune", help="DE hyperparameter grid (resumable; results as JSON lines + Markdown table)")
    surrogate_args(u, arch=False)
    u.add_argument("--layers", default="2,3,4,5", help="hidden layer counts (default 2,3,4,5)")
    u.add_argument("--widths", default="256,512,1024", help="widths (default 256,512,1024)")
    u.add_argument("--batches", default="256,512,1024", help="batch sizes (default 256,512,1024)")
    u.add_argument("--members-grid", default="5,10,25,50", help="ensemble sizes of stage 2 (default 5,10,25,50)")
    u.add_argument("--results", default="runs/tune/results.jsonl", help="results file; a rerun resumes it")
    u.set_defaults(func=_cmd_tune)

    e = sub.add_parser(
        "experiment1", help="DE vs GP on the 10k/20k/50k training sets: table + figure (a rerun into --out resumes)"
    )
    surrogate_args(e)
    gp_args(e, gp_fit_points=1000)
    e.add_argument("--sizes", default="10k,20k,50k", help="training sets (default 10k,20k,50k)")
    e.add_argument("--repeats", type=int, default=5, help="independent trainings per set (default 5)")
    e.add_argument("--gp-repeats", type=int, default=None, help="GP trainings per set (default: --repeats)")
    e.add_argument(
        "--out",
        default="runs/experiment1",
        help="output directory (default runs/experiment1); trainings recorded there with the same settings are skipped",
    )
    e.set_defaults(func=_cmd_experiment1)


def add_bench_args(b: argparse.ArgumentParser) -> None:
    """Flags of `bench surrogate`; its data options (`--test`, `--seed`, ...) serve the other benchmarks too."""
    surrogate_args(b, members=5, width=128, layers=3, batch=False)
    gp_args(b, gp_fit_points=1000)
    b.add_argument("--speedup-epochs", type=int, default=5, help="surrogate: epochs of the batched/sequential timing")
    b.add_argument("--no-linear", action="store_true", help="surrogate: skip the linear-in-magnitude DE")


def run_bench(args: argparse.Namespace) -> int:
    """`offline-tools bench surrogate`."""
    import torch

    from .benchmark import run_benchmark

    torch.set_num_threads(args.threads)
    jitters = tuple(float(j) for j in args.jitters.split(","))
    result = run_benchmark(
        _load(args, "train"),
        _load(args, "test"),
        _de_settings(args),
        _gp_settings(args),
        jitters,
        speedup_epochs=args.speedup_epochs,
        linear=not args.no_linear,
        log=log,
    )
    emit_json(result)
    return 0


def data_args(sp: argparse.ArgumentParser) -> None:
    """Dataset, seed and thread options of the surrogate commands."""
    if not any(a.dest == "model" for a in sp._actions):
        model_arg(sp)
    sp.add_argument("--data", help="dataset directory (default data/<model name>)")
    sp.add_argument("--train", help="training set file (default <data>/train_10k.npz)")
    sp.add_argument("--test", help="test set file (default <data>/test_10k.npz; train-*: only if given)")
    sp.add_argument("--seed", type=int, default=0, help="seed of initialisation, shuffles and splits (default 0)")
    # one thread: on this 2-core shared machine two OpenMP threads ran 10-60x slower (spin waits)
    sp.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")


def surrogate_args(sp, members=10, width=256, layers=3, max_epochs=1000, batch=True, arch=True) -> None:
    """Deep-ensemble options (arch=False: only data and epoch limit, for the grid search)."""
    data_args(sp)
    if arch:
        sp.add_argument("--members", type=int, default=members, help=f"ensemble members (default {members})")
        sp.add_argument("--layers", type=int, default=layers, help=f"hidden layers (default {layers})")
        sp.add_argument("--width", type=int, default=width, help=f"hidden width (default {width})")
        if batch:
            sp.add_argument("--batch", type=int, default=256, help="batch size (default 256)")
    sp.add_argument("--max-epochs", type=int, default=max_epochs, help=f"epoch limit (default {max_epochs})")
    sp.add_argument("--patience", type=int, default=10, help="early stopping: epochs without improvement (default 10)")
    sp.add_argument(
        "--min-delta",
        type=float,
        default=1e-4,
        help="early stopping: least improvement of the normalised validation MSE that counts (default 1e-4)",
    )


def gp_args(sp, gp_fit_points=None, tuned: bool = True) -> None:
    """Exact-GP options; `tuned`: the command tunes over --jitters (train-gp takes one --jitter)."""
    sp.add_argument(
        "--gp-fit-points",
        type=int,
        default=gp_fit_points,
        help=f"fit GP hyperparameters on this many rows (0: all; default {gp_fit_points or 'all'})",
    )
    sp.add_argument(
        "--gp-fit-subset",
        choices=["rows", "runups"],
        default="rows",
        help="how the --gp-fit-points subset is drawn: random rows (default) or whole run-ups",
    )
    sp.add_argument("--gp-max-iter", type=int, default=1000, help="GP Adam iterations limit (default 1000)")
    sp.add_argument("--memory-limit-gib", type=float, default=None, help="GP memory limit (default MemAvailable)")
    if tuned:
        sp.add_argument("--jitters", default="0.1,0.5,0.75", help="GP jitters tuned over (default 0.1,0.5,0.75)")
