"""`cvsi-can replay`: offline, deterministic, candump-compatible replay (docs/replay.md).

Exit status: 0 every input replayed with usable data; 1 some input failed (unreadable,
malformed, or an output could not be written; the others are still replayed); 2 a usage or
configuration error (nothing was read); 3 no input failed but some gave no usable data (no
frames, none of the profile's, no output frames with ``--ticks-from-log``), unless
``--allow-empty``.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
from pathlib import Path
from types import FrameType
from typing import Any

from ..config import Config, ConfigError
from ..io.candump import LogError
from ..io.outputs import STDIO, OutputError, check_not_inputs, printable
from ..replay import (
    DEFAULT_MAX_GAP,
    ProgressBar,
    ReplayOptions,
    ReplaySummary,
    check_max_gap,
    no_usable_data,
    replay_file,
)
from .common import add_config_options, config_from_args

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_NO_DATA = 0, 1, 2, 3

LOG_SUFFIX = ".cvsi.log"
CSV_SUFFIX = ".cvsi.csv"


def add_subparser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "replay",
        help="replay CAN logs offline through the monitor (candump, ASC, BLF, TRC, CSV)",
        description=(
            "Replay logs through the same core as the daemon, on the logs' own clock. Inputs ending in "
            ".log/.candump/.txt (optionally .gz) are candump -l/-L text; other suffixes are read by "
            "python-can (ASC, BLF, TRC, CSV, ...). With several inputs, -o and --csv name a directory "
            "(DIR/STEM.cvsi.log, DIR/STEM.cvsi.csv) or a pattern containing {stem}. IN '-' is standard "
            "input (candump text, plain or gzip); -o - / --csv - write to standard output. Files are "
            "written atomically; FIFOs and devices are written to directly. A summary of each input goes "
            "to stderr. Exit status: 0 ok, 1 some input failed, 2 usage or config error, 3 no usable data."
        ),
    )
    p.add_argument("inputs", nargs="+", metavar="IN", help="log file(s); '-' = standard input")
    p.add_argument(
        "-o", "--output", metavar="OUT.log", help="candump -l log of the CVSI_Status frames (file, DIR or pattern)"
    )
    p.add_argument("--csv", metavar="OUT.csv", help="one row per tick: " + "time,speed,steering_wheel_angle,...,valid")
    p.add_argument("--merge", action="store_true", help="-o also carries the input frames, interleaved in time order")
    p.add_argument(
        "--ticks-from-log",
        action="store_true",
        help="tick at the output frames found in the log (a daemon --record) instead of at t0 + k/rate",
    )
    p.add_argument(
        "--skip-bad", action="store_true", help="skip malformed lines (counted and reported) instead of stopping"
    )
    p.add_argument(
        "--max-gap",
        metavar="S",
        type=float,
        default=DEFAULT_MAX_GAP,
        help=(
            "a timestamp step larger than this (either way) is a gap: the replay clock advances by S"
            f" (default {DEFAULT_MAX_GAP:g})"
        ),
    )
    p.add_argument("-j", "--jobs", metavar="N", type=int, default=1, help="replay N inputs in parallel (processes)")
    p.add_argument("--per-frame", action="store_true", help="use the per-frame reader instead of the vectorized one")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (it is shown only on a terminal anyway)")
    p.add_argument(
        "--allow-empty",
        action="store_true",
        help="exit 0 even when an input gives no usable data (no frames, none of the profile's); default: exit 3",
    )
    add_config_options(p)
    p.set_defaults(func=_run)


def _stem(path: str) -> str:
    name = Path(path).name
    if name.lower().endswith(".gz"):
        name = name[:-3]
    return Path(name).stem or name


def resolve_output(spec: str | None, input_path: str, several: bool, suffix: str) -> str | None:
    """Where one input's output goes: a file, DIR/STEM+suffix, or a {stem}/{name} pattern."""
    if not spec:
        return None
    if spec == STDIO:
        if several:
            raise ValueError("-: with several inputs, expected a directory or a pattern containing {stem}")
        return STDIO
    if "{stem}" in spec or "{name}" in spec:
        return spec.replace("{stem}", _stem(input_path)).replace("{name}", Path(input_path).name)
    if spec.endswith(("/", os.sep)) or Path(spec).is_dir():
        return str(Path(spec) / f"{_stem(input_path)}{suffix}")
    if several:
        raise ValueError(f"{spec}: with several inputs, expected a directory or a pattern containing {{stem}}")
    return spec


def _plan(args: argparse.Namespace) -> list[tuple[str, str | None, str | None]]:
    several = len(args.inputs) > 1
    jobs = []
    seen: dict[str, str] = {}
    if args.inputs.count(STDIO) > 1:
        raise ValueError("-: standard input can be read only once")
    for inp in args.inputs:
        log_out = resolve_output(args.output, inp, several, LOG_SUFFIX)
        csv_out = resolve_output(args.csv, inp, several, CSV_SUFFIX)
        if log_out == STDIO and csv_out == STDIO:
            raise ValueError("-o - and --csv -: only one output can go to standard output")
        # an output that is an input (same name, a symlink or a hard link) is refused before
        # anything is read or written
        check_not_inputs((log_out, csv_out), args.inputs)
        for out in (log_out, csv_out):
            if out is None or out == STDIO:
                continue
            try:
                key = os.path.realpath(out)
            except (OSError, RuntimeError, ValueError) as exc:
                raise ValueError(f"{out}: cannot resolve: {exc}") from None
            if key in seen:
                raise ValueError(f"{out}: written twice (for {seen[key]} and {inp})")
            seen[key] = inp
            parent = Path(out).parent
            if spec_dir_wanted(args, out) and not parent.exists():
                try:
                    parent.mkdir(parents=True, exist_ok=True)
                except OSError as exc:
                    raise ValueError(f"{out}: cannot create directory {parent}: {exc.strerror}") from None
            if not parent.is_dir():
                raise ValueError(f"{out}: directory {parent} does not exist")
        jobs.append((inp, log_out, csv_out))
    return jobs


def spec_dir_wanted(args: argparse.Namespace, out: str) -> bool:
    """A trailing '/' on -o/--csv asks for the directory to be created."""
    return any(s is not None and s.endswith(("/", os.sep)) and out.startswith(s) for s in (args.output, args.csv))


def _terminate(signum: int, frame: FrameType | None) -> None:
    # turn SIGTERM into an exception so that half-written outputs are removed
    raise SystemExit(128 + signum)


def _job(
    inp: str,
    log_out: str | None,
    csv_out: str | None,
    config: Config,
    options: ReplayOptions,
    show_progress: bool,
) -> tuple[str, Any]:
    """One input, on its own: ("ok" | "empty", summary[, why]) or ("error", one line)."""
    bar = ProgressBar(Path(inp).name) if show_progress else None
    try:
        summary = replay_file(inp, config, options=options, log_out=log_out, csv_out=csv_out, progress=bar)
    except (LogError, OutputError, ConfigError) as exc:
        return "error", str(exc)
    except OSError as exc:
        return "error", f"{printable(inp)}: {exc.strerror or exc}"
    except (KeyboardInterrupt, SystemExit):
        raise
    except Exception as exc:  # a bug: this input fails, the batch goes on
        return "error", f"{printable(inp)}: internal error ({type(exc).__name__}: {printable(str(exc))[:200]})"
    finally:
        if bar is not None:
            bar.close()
    why = no_usable_data(summary, options, config)
    if why is not None:
        return "empty", (summary, why)
    return "ok", summary


def _worker_init() -> None:
    signal.signal(signal.SIGTERM, _terminate)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles ^C


def _report(inp: str, status: str, result: Any) -> str:
    """Print one input's outcome to stderr; returns its status."""
    if status in ("ok", "empty"):
        summary: ReplaySummary = result if status == "ok" else result[0]
        print(summary.format(), file=sys.stderr)
        if status == "empty":
            print(f"cvsi-can replay: {printable(summary.path)}: {result[1]}", file=sys.stderr)
        for out in summary.outputs:
            print(f"  wrote {printable(out)}", file=sys.stderr)
        return status
    print(f"cvsi-can replay: {result}", file=sys.stderr)
    return status


def _check_inputs(inputs: list[str]) -> str | None:
    """A missing input, or a directory, before anything runs (FIFOs and devices are fine)."""
    for inp in inputs:
        if inp == STDIO:
            continue
        try:
            os.stat(inp)
        except FileNotFoundError:
            return f"{printable(inp)}: no such file"
        except (OSError, ValueError) as exc:
            return f"{printable(inp)}: cannot read: {getattr(exc, 'strerror', None) or exc}"
        if os.path.isdir(inp):
            name = printable(inp)
            return f"{name}: is a directory; expected a log file (give its files, e.g. {name}/*.log)"
    return None


def _run(args: argparse.Namespace) -> int:
    from ..config import store_parsed_tables
    from ..io.plan import store_plans

    store_plans()  # this command writes the DBC plans it builds (the next replay starts without cantools)
    # ... and the parsed tables of its config files (the next one starts without tomllib): only
    # while it loads them, so a caller in the same process (tests, a notebook) writes none after
    storing = store_parsed_tables()
    try:
        config = config_from_args(args)
    finally:
        store_parsed_tables(storing)
    if args.jobs < 1:
        print(f"cvsi-can replay: --jobs {args.jobs}: expected at least 1", file=sys.stderr)
        return EXIT_USAGE
    try:
        check_max_gap(args.max_gap, float(config.loop.rate))
    except ValueError as exc:
        print(f"cvsi-can replay: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if args.merge and not args.output:
        print("cvsi-can replay: --merge needs -o", file=sys.stderr)
        return EXIT_USAGE
    problem = _check_inputs(args.inputs)
    if problem is not None:
        print(f"cvsi-can replay: {problem}", file=sys.stderr)
        return EXIT_USAGE
    try:
        jobs = _plan(args)
    except (ValueError, OutputError) as exc:
        print(f"cvsi-can replay: {printable(str(exc))}", file=sys.stderr)
        return EXIT_USAGE
    options = ReplayOptions(
        max_gap=args.max_gap,
        ticks_from_log=args.ticks_from_log,
        skip_bad=args.skip_bad,
        merge=args.merge,
        vectorized=not args.per_frame,
    )
    previous = signal.signal(signal.SIGTERM, _terminate)
    outcomes: list[str] = []
    try:
        if args.jobs == 1 or len(jobs) == 1:
            for inp, log_out, csv_out in jobs:
                status, result = _job(inp, log_out, csv_out, config, options, not args.no_progress)
                outcomes.append(_report(inp, status, result))
        else:
            files_bar = ProgressBar("files") if not args.no_progress else None
            import multiprocessing  # here: only -j N needs it (~4 ms of start-up otherwise)

            # multiprocessing.Pool, not concurrent.futures: terminate() stops the workers at
            # once on ^C / SIGTERM (their SIGTERM handler removes their partial outputs)
            pool = multiprocessing.Pool(min(args.jobs, len(jobs)), initializer=_worker_init)
            try:
                pending = [pool.apply_async(_job, (inp, lo, co, config, options, False)) for inp, lo, co in jobs]
                for done, (res, (inp, _, _)) in enumerate(zip(pending, jobs, strict=True), 1):
                    status, result = res.get()
                    if files_bar is not None:
                        files_bar.close()
                    outcomes.append(_report(inp, status, result))
                    if files_bar is not None:
                        files_bar(done, len(jobs))
                pool.close()
            except BaseException:
                pool.terminate()
                raise
            finally:
                pool.join()
            if files_bar is not None:
                files_bar.close()
    except KeyboardInterrupt:
        print("cvsi-can replay: interrupted; no output written for unfinished inputs", file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGTERM, previous)
    failed = outcomes.count("error")
    if failed and len(outcomes) > 1:
        print(f"cvsi-can replay: {failed} of {len(outcomes)} inputs failed", file=sys.stderr)
    if failed:
        return EXIT_FAILED
    if "empty" in outcomes and not args.allow_empty:
        return EXIT_NO_DATA
    return EXIT_OK
