"""`farm export DIR --format lerobot|hpt-zarr --out OUT`: write datasets in formats other tools read."""
from __future__ import annotations

import sys
from pathlib import Path

NAME = "export"
HELP = "export one dataset (or every dataset under DIR) as LeRobotDataset v3 or the HPT zarr replay buffer"

FORMATS = ("lerobot", "hpt-zarr")


def add_arguments(parser) -> None:
    parser.add_argument("directory", type=Path, help="a dataset directory, or a parent of many")
    parser.add_argument("--format", required=True, choices=FORMATS, help="output format")
    parser.add_argument("--out", type=Path, required=True,
                        help="output directory (for a parent DIR: one sub-directory per dataset)")
    parser.add_argument("--allow-incomplete", action="store_true",
                        help="export datasets whose generation has not finished")


def run(args) -> int:
    from generators.dataset.export_lerobot import export_lerobot
    from generators.dataset.export_zarr import export_hpt_zarr
    from generators.dataset.lock import lock_outputs
    from generators.dataset.verify import find_datasets, verify_dataset

    exporter = {"lerobot": export_lerobot, "hpt-zarr": export_hpt_zarr}[args.format]
    datasets = find_datasets(args.directory)
    for d in datasets:  # refuse before writing anything: an export of a broken dataset looks valid
        problems = verify_dataset(d, args.allow_incomplete).problems
        if problems:
            raise ValueError(f"{d} fails `farm verify`: {problems[0]}")
    single = len(datasets) == 1 and datasets[0] == args.directory
    targets = [args.out if single else args.out / d.name for d in datasets]
    for d, target in zip(datasets, targets):
        if target.resolve() == d.resolve():
            raise ValueError(f"--out {args.out} is the dataset {d} itself; export into a new directory")
    with lock_outputs(targets, "farm export"):  # every target, before anything is written to any
        for d, target in zip(datasets, targets):
            exporter(d, target)
            print(f"{d} -> {target}", file=sys.stderr)
    print(f"exported {len(datasets)} dataset(s) as {args.format} into {args.out}")
    return 0
