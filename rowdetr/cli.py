"""The `rowdetr` command line: one sub-command per job, each a thin layer over the library.

Heavy modules (torch, the model) are imported inside the commands that need them, so
`rowdetr eval` starts in a fraction of a second.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from rowdetr.predictors import CLASSICAL, RUNTIMES, TORCH, runtime_refusal


class CliError(Exception):
    """A problem with the user's input: printed as one line naming the file, exit status 2."""


def _size(text: str) -> tuple[int, int]:
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must look like 640x384, got {text!r}") from None
    if width < 32 or height < 32:
        raise argparse.ArgumentTypeError(f"size must be at least 32x32, got {text!r}")
    return width, height


def run_eval(args: argparse.Namespace) -> None:
    from rowdetr.evaluation import evaluate_folders

    report = evaluate_folders(
        args.gt, args.pred, score_threshold=args.threshold, allow_missing=args.allow_missing
    )
    print(report.format_table())
    if args.json:
        Path(args.json).write_text(json.dumps(report.to_dict(), indent=2))
        print(f"wrote {args.json}")


def run_synth(args: argparse.Namespace) -> None:
    from rowdetr.data.synthetic import PRESETS, write_dataset

    if args.preset not in PRESETS:
        raise CliError(f"unknown preset {args.preset!r}; choose one of {', '.join(sorted(PRESETS))}")
    if args.count < 1:
        raise CliError("--count must be at least 1")
    paths = write_dataset(args.preset, args.count, args.seed, args.size, Path(args.out), progress=True)
    print(f"wrote {len(paths)} images and labels to {args.out}")


def run_train(args: argparse.Namespace) -> None:
    from rowdetr.checkpoint import CheckpointError
    from rowdetr.finetune import SettingError
    from rowdetr.train import load_train_config, train

    try:
        config = load_train_config(args.preset, args.config)
    except (ValueError, OSError) as error:
        raise CliError(f"{args.config or args.preset}: {error}") from error
    overrides = {"epochs": args.epochs, "batch_size": args.batch_size, "lr": args.lr, "workers": args.workers,
                 "checkpoint_minutes": args.checkpoint_minutes, "freeze": args.freeze,
                 "freeze_epochs": args.freeze_epochs, "mix": args.mix, "max_minutes": args.max_minutes,
                 "val_fraction": args.val_fraction, "val_every_minutes": args.val_every_minutes,
                 "input_size": args.input_size}
    for key, value in overrides.items():
        if value is not None:
            setattr(config, key, value)
    try:
        best = train(config, args.data, args.out, val_dir=args.val, resume=args.resume, device=args.device,
                     skip_bad=args.skip_bad, backbone_weights=args.backbone_weights, init=args.init)
    except SettingError as error:
        raise CliError(f"{error.option} {error.value}: {error.reason}") from error
    except CheckpointError as error:
        raise CliError(str(error)) from error
    print(f"best checkpoint: {best}")


def run_predict(args: argparse.Namespace) -> None:
    from rowdetr.inspect.frames import is_video

    if args.every < 1:
        raise CliError(f"--every {args.every}: must be at least 1")
    if args.batch_size < 1:
        raise CliError(f"--batch-size {args.batch_size}: must be at least 1")
    if args.threads is not None and args.threads < 1:
        raise CliError(f"--threads {args.threads}: must be at least 1")
    check_runtime(args)
    if not args.images and not (args.ray and Path(args.ray).exists()):
        raise CliError("give at least one image file, folder, list of images or video")
    if args.ray is not None:
        run_predict_on_ray(args)
        return
    has_video = any(is_video(Path(item)) and Path(item).is_file() for item in args.images)
    if args.rerun or args.rerun_connect or has_video:
        if args.model == CLASSICAL:
            raise CliError(f"--model {CLASSICAL}: {NO_INTERMEDIATES_HINT}; videos and --rerun need a network")
        if args.runtime != TORCH:
            raise CliError(f"--runtime {args.runtime}: videos and --rerun record the network's intermediates, "
                           f"which only --runtime {TORCH} computes")
        if args.out is None and not (args.rerun or args.rerun_connect):
            raise CliError("give --out (JSON and overlays), --rerun FILE.rrd or --rerun-connect HOST:PORT")
        if args.rerun_connect:
            from rowdetr.inspect.recording import grpc_url

            try:
                grpc_url(args.rerun_connect)
            except ValueError as error:
                raise CliError(f"--rerun-connect: {error}") from None
        from rowdetr.inspect.predict import predict_frames  # imports rerun: only when asked for

        predict_frames(args.images, rerun_path=Path(args.rerun) if args.rerun else None,
                       rerun_connect=args.rerun_connect, out_dir=Path(args.out) if args.out else None,
                       checkpoint=args.model, threshold=args.threshold, batch_size=args.batch_size,
                       every=args.every, overlays=not args.no_overlays, refine=args.refine,
                       field_prior=args.field_prior, with_classical=args.with_classical)
        return
    if args.out is None:
        raise CliError("give --out (JSON and overlays), --rerun FILE.rrd or --rerun-connect HOST:PORT")
    from rowdetr.predict_files import predict_files

    predict_files(args.images, Path(args.out), checkpoint=args.model, threshold=args.threshold,
                  batch_size=args.batch_size, overlays=not args.no_overlays, refine=args.refine,
                  field_prior=args.field_prior, runtime=args.runtime, threads=args.threads,
                  with_classical=args.with_classical)


LOCAL_RAY = ""  # `--ray` without an address: start a local Ray


def run_predict_on_ray(args: argparse.Namespace) -> None:
    """`rowdetr predict --ray [ADDRESS]`: the same files from a Ray Data pipeline (`rowdetr.ray_predict`)."""
    sources = list(args.images)
    address = args.ray
    if address and Path(address).exists():  # `--ray SOURCE ...`: argparse took the first source for the address
        sources.insert(0, address)
        address = LOCAL_RAY
    for option in ("ray_actors", "ray_threads"):
        if getattr(args, option) < 1:
            raise CliError(f"--{option.replace('_', '-')} {getattr(args, option)}: must be at least 1")
    if args.ray_gpus < 0:
        raise CliError(f"--ray-gpus {args.ray_gpus}: must be at least 0")
    if args.rerun or args.rerun_connect:
        raise CliError("--ray writes JSON and overlays; record with --rerun without --ray")
    if args.out is None:
        raise CliError("--ray needs --out (the folder for labels/ and overlays/)")
    try:
        from rowdetr.ray_predict import RayOptions, predict_on_ray
    except ImportError as error:
        if not (error.name or "").startswith("ray"):
            raise
        raise CliError(f"--ray needs Ray ({error.name} is missing): pip install 'rowdetr[ray]'") from None
    options = RayOptions(address=address or None, actors=args.ray_actors, threads=args.ray_threads,
                         gpus=args.ray_gpus, decode=args.ray_decode)
    predict_on_ray(sources, Path(args.out), options, checkpoint=args.model, threshold=args.threshold,
                   batch_size=args.batch_size, overlays=not args.no_overlays, refine=args.refine,
                   field_prior=args.field_prior, runtime=args.runtime, every=args.every,
                   with_classical=args.with_classical)


LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")
NO_INTERMEDIATES_HINT = "the classical detector has no network intermediates to show"


def add_postprocess_arguments(parser: argparse.ArgumentParser) -> None:
    """--refine/--no-refine, --with-classical and --field-prior/--no-field-prior: what `rowdetr predict` and
    `rowdetr serve` do to the network's rows."""
    parser.add_argument("--refine", action=argparse.BooleanOptionalAction, default=True,
                        help="move the network's rows onto the plants of each photo, at its own resolution "
                             "(default: on)")
    parser.add_argument("--with-classical", action=argparse.BooleanOptionalAction, default=False,
                        help="merge the rows with the classical detector's: a row it finds on more plants takes "
                             "the network row's place, and one the network skipped between its rows is added "
                             "(about 90 ms more per 640x384 photo; default: off)")
    parser.add_argument("--field-prior", action=argparse.BooleanOptionalAction, default=False,
                        help="then fill, extend and drop rows by their field's spacing law (default: off)")


def add_runtime_argument(parser: argparse.ArgumentParser) -> None:
    """--runtime: what runs the network, for `rowdetr predict` and `rowdetr serve`."""
    parser.add_argument("--runtime", default=TORCH, choices=RUNTIMES,
                        help="run the network in torch or in ONNX Runtime on the CPU, fp32 or int8 (the checkpoint "
                             "is exported to ONNX, and quantized, on first use; --model may also be a file from "
                             "`rowdetr export-onnx` or `rowdetr quantize`); default: %(default)s")


def check_runtime(args: argparse.Namespace) -> None:
    """--runtime and --model together, refused before anything loads."""
    refusal = runtime_refusal(args.model, args.runtime)
    if refusal is not None:
        raise CliError(refusal)


def run_inspect(args: argparse.Namespace) -> None:
    if not args.viser:
        raise CliError("choose a viewer: --viser (for rerun: rowdetr predict --rerun FILE.rrd IMAGES...)")
    if args.host not in LOOPBACK_HOSTS and not args.allow_remote:
        raise CliError(f"--host {args.host}: only loopback by default; add --allow-remote to listen on {args.host}")
    if args.model == CLASSICAL:
        raise CliError(f"--model {CLASSICAL}: {NO_INTERMEDIATES_HINT}; inspect a network's checkpoint")
    import time

    from rowdetr.inference import Predictor
    from rowdetr.inspect.viser_view import FrameCatalog, ViserInspector, image_loader
    from rowdetr.predict_files import collect_images
    from rowdetr.weights import default_checkpoint

    paths = collect_images(args.images)
    predictor = Predictor.from_checkpoint(args.model or default_checkpoint())
    catalog = FrameCatalog({path.name: image_loader(predictor, path) for path in paths})
    inspector = ViserInspector(catalog, host=args.host, port=args.port, threshold=args.threshold)
    print(f"viser view of {len(paths)} images ({predictor.model_version}): {inspector.url}  (Ctrl-C to stop)",
          flush=True)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
    finally:
        inspector.stop()


def run_export(args: argparse.Namespace) -> None:
    from rowdetr.train import export_checkpoint

    version = export_checkpoint(args.checkpoint, args.out)
    print(f"wrote {args.out} ({version})")


def run_export_onnx(args: argparse.Namespace) -> None:
    from rowdetr.checkpoint import CheckpointError
    from rowdetr.onnx_export import OPSET, export_checkpoint

    if Path(args.out).suffix.lower() != ".onnx":
        raise CliError(f"{args.out}: name the ONNX file *.onnx (that is how --model tells it from a checkpoint)")
    try:
        exported = export_checkpoint(args.checkpoint, args.out)
    except CheckpointError as error:
        raise CliError(str(error)) from error
    print(f"wrote {exported.path} ({exported.model_version}, opset {OPSET}, any batch size, "
          f"{exported.config.input_width}x{exported.config.input_height} RGB uint8 images)")


def run_quantize(args: argparse.Namespace) -> None:
    from rowdetr.checkpoint import CheckpointError
    from rowdetr.quantize import DEFAULT_CALIBRATION, QuantizeError, quantize

    if Path(args.out).suffix.lower() != ".onnx":
        raise CliError(f"{args.out}: name the ONNX file *.onnx (that is how --model tells it from a checkpoint)")
    if not Path(args.source).is_file():
        raise CliError(f"{args.source}: no such checkpoint or ONNX file")
    try:
        calibration = DEFAULT_CALIBRATION if args.calibration is None else args.calibration
        quantized = quantize(args.source, args.out, calibration)
    except (QuantizeError, CheckpointError) as error:
        raise CliError(str(error)) from error
    except ValueError as error:  # an ONNX file `rowdetr export-onnx` did not write
        raise CliError(f"{args.source}: {error}") from error
    print(f"wrote {quantized.path} ({quantized.model_version}, int8 QDQ; run it with --runtime onnx-int8)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rowdetr", description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)

    evaluate = commands.add_parser("eval", help="score predictions against ground truth")
    evaluate.add_argument("--gt", required=True, help="folder of ground-truth JSON (reference format)")
    evaluate.add_argument("--pred", required=True, help="folder of prediction JSON (reference format)")
    evaluate.add_argument("--json", help="also write the metrics to this JSON file")
    evaluate.add_argument("--threshold", type=float, help="ignore predicted rows scoring below this")
    evaluate.add_argument(
        "--allow-missing", action="store_true", help="score images without a prediction file as empty"
    )
    evaluate.set_defaults(handler=run_eval)

    synth = commands.add_parser("synth", help="generate synthetic field images with exact rows")
    synth.add_argument("--preset", default="mixed")
    synth.add_argument("--count", type=int, default=100)
    synth.add_argument("--seed", type=int, default=0)
    synth.add_argument("--size", type=_size, default=(640, 384), help="WIDTHxHEIGHT, e.g. 640x384")
    synth.add_argument("--out", required=True)
    synth.set_defaults(handler=run_synth)

    trainer = commands.add_parser("train", help="train a model on folders of images/ and labels/")
    source = trainer.add_mutually_exclusive_group()
    source.add_argument("--preset", default="demo", help="tiny, demo or full")
    source.add_argument("--config", help="a TOML file of TrainConfig settings (may name a preset)")
    trainer.add_argument("--data", required=True, help="training folder with images/ and labels/")
    trainer.add_argument("--val", help="validation folder with images/ and labels/")
    trainer.add_argument("--out", required=True, help="output folder: checkpoints, history, plot")
    trainer.add_argument("--resume", help="continue from this checkpoint (OUT/last.pt)")
    trainer.add_argument("--init", help="start from this checkpoint's model and weights, with a fresh schedule")
    trainer.add_argument("--device", help="cpu or cuda (default: cuda when available)")
    trainer.add_argument("--epochs", type=int)
    trainer.add_argument("--batch-size", type=int)
    trainer.add_argument("--lr", type=float)
    trainer.add_argument("--workers", type=int)
    trainer.add_argument("--checkpoint-minutes", type=float,
                         help="also write OUT/last.pt this often within an epoch, so --resume loses at most this "
                              "much (default 10; 0: only at the end of each epoch)")
    trainer.add_argument("--freeze", metavar="backbone|all-but-heads",
                         help="hold the backbone, or everything but the output heads, fixed for the first "
                              "--freeze-epochs epochs (a fine-tune)")
    trainer.add_argument("--freeze-epochs", type=int, metavar="K", help="how many epochs --freeze lasts")
    trainer.add_argument("--mix", metavar="PRESET:N",
                         help="add N new synthetic images of that `rowdetr synth` preset to every epoch, against "
                              "forgetting (never to validation), e.g. field:32")
    trainer.add_argument("--max-minutes", type=float, metavar="M",
                         help="stop cleanly after M minutes: last.pt (resumable) and the best.pt so far; the "
                              "learning rate anneals to its floor by then")
    trainer.add_argument("--val-every-minutes", type=float, metavar="M",
                         help="validate and plot at most every M minutes (and always after the last epoch), for "
                              "epochs of a few images that take seconds (default 0: after every epoch)")
    trainer.add_argument("--val-fraction", type=float, metavar="F",
                         help="without --val: hold out this share of the labeled images for validation "
                              "(seeded; listed in OUT/split.json), best.pt by its metrics")
    trainer.add_argument("--input-size", type=_size, metavar="WxH",
                         help="train the model at this input size instead of its preset's or --init checkpoint's "
                              "(multiples of 32), e.g. --init rowdetr/weights/demo.pt --input-size 448x256")
    trainer.add_argument("--skip-bad", action="store_true", help="skip bad samples (counted in the log)")
    trainer.add_argument("--backbone-weights", help="ImageNet state_dict file (torchvision/timm names)")
    trainer.set_defaults(handler=run_train)

    predict = commands.add_parser("predict", help="predict rows in images or videos; JSON, overlays, rerun")
    # "*", checked in run_predict: `--ray` may have taken the first one for its ADDRESS
    predict.add_argument("images", nargs="*", help="image files, folders of images, .txt lists of image paths, "
                                                   "or video files")
    predict.add_argument("--out", help="folder for labels/ (JSON) and overlays/ (needed unless --rerun*)")
    predict.add_argument("--model", help="checkpoint, or 'classical' for the training-free baseline detector "
                                         "(JSON and overlays only: it has no intermediates to record; "
                                         "default: the shipped demo model)")
    predict.add_argument("--threshold", type=float, default=0.5)
    add_postprocess_arguments(predict)
    add_runtime_argument(predict)
    predict.add_argument("--threads", type=int, help="threads for the network (default: the runtime's own)")
    predict.add_argument("--batch-size", type=int, default=8)
    predict.add_argument("--no-overlays", action="store_true", help="write JSON only")
    predict.add_argument("--rerun", metavar="FILE.rrd",
                         help="also write a rerun recording: one frame per image, with the model's intermediates")
    predict.add_argument("--rerun-connect", metavar="HOST:PORT",
                         help="stream the same to a running rerun viewer (e.g. 127.0.0.1:9876)")
    predict.add_argument("--every", type=int, default=1, metavar="N", help="video input: every N-th frame")
    predict.add_argument("--ray", nargs="?", const=LOCAL_RAY, metavar="ADDRESS",
                         help="run as a Ray Data pipeline (needs rowdetr[ray]): on the Ray cluster at ADDRESS "
                              "(e.g. ray://head:10001 or auto), or on a local Ray without one; resumes in --out")
    predict.add_argument("--ray-actors", type=int, default=1, metavar="N", help="--ray: predictors in the pool")
    predict.add_argument("--ray-threads", type=int, default=1, metavar="T", help="--ray: CPU threads per predictor")
    predict.add_argument("--ray-gpus", type=float, default=0.0, metavar="G",
                         help="--ray: GPUs per predictor (default 0: predict on the CPU)")
    # rowdetr.ray_predict.DECODE_PLACES, spelled out: that module imports Ray, an optional extra.
    predict.add_argument("--ray-decode", choices=("auto", "tasks", "actors"), default="auto",
                         help="--ray: decode images in tasks beside the actors or in the actors themselves "
                              "(default auto: in the actors where they take every CPU)")
    predict.set_defaults(handler=run_predict)

    inspect = commands.add_parser("inspect", help="look inside the model on images (viser view)")
    inspect.add_argument("images", nargs="+", help="image files or folders")
    inspect.add_argument("--viser", action="store_true", help="serve a viser view (a web page with a GUI)")
    inspect.add_argument("--port", type=int, default=8080, help="viser port (the next free one if taken)")
    inspect.add_argument("--host", default="127.0.0.1")
    inspect.add_argument("--allow-remote", action="store_true", help="allow a non-loopback --host")
    inspect.add_argument("--model", help="checkpoint (default: the shipped demo model)")
    inspect.add_argument("--threshold", type=float, default=0.5, help="initial threshold of the view")
    inspect.set_defaults(handler=run_inspect)

    export = commands.add_parser("export", help="strip a training checkpoint down to what predicting needs")
    export.add_argument("checkpoint")
    export.add_argument("out")
    export.set_defaults(handler=run_export)

    export_onnx = commands.add_parser("export-onnx", help="write a checkpoint's network as an ONNX file "
                                                          "(standard operators, any batch size)")
    export_onnx.add_argument("checkpoint")
    export_onnx.add_argument("out", help="the ONNX file to write, *.onnx")
    export_onnx.set_defaults(handler=run_export_onnx)

    quantize = commands.add_parser("quantize", help="write the network with int8 weights and activations "
                                                    "(static, calibrated on synthetic fields) for --runtime onnx-int8")
    quantize.add_argument("source", metavar="ONNX_OR_CKPT", help="a checkpoint, or its file from `rowdetr export-onnx`")
    quantize.add_argument("out", help="the ONNX file to write, *.onnx")
    quantize.add_argument("--calibration", type=int, metavar="N",
                          help="synthetic images the activations' ranges are measured on (default: 64, as "
                               "--runtime onnx-int8 quantizes a checkpoint)")
    quantize.set_defaults(handler=run_quantize)
    return parser


def main(argv: Sequence[str] | None = None,
         extend: Callable[[argparse._SubParsersAction], None] | None = None) -> int:
    """Run one sub-command. `extend` adds more (the server's, from app.cli, so that this library
    never imports the web stack)."""
    from rowdetr.data.labels import LabelFileError
    from rowdetr.geometry import RowGeometryError

    parser = build_parser()
    if extend is not None:
        extend(next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)))
    args = parser.parse_args(argv)
    handler: Callable[[argparse.Namespace], None] = args.handler
    try:
        handler(args)
    except (CliError, LabelFileError, RowGeometryError) as error:
        print(f"rowdetr {args.command}: error: {error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
