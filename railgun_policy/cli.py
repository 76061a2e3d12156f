"""The ``railgun`` command line: one ``add_<name>_parser(subparsers)`` function per subcommand, each
setting ``func`` to the function that runs it; add a subcommand by appending to `SUBCOMMANDS`."""

from __future__ import annotations

import argparse
import sys


def add_solve_parser(sub) -> None:
    """``railgun solve``: run a planner or baseline on instance files, write POGEMA-style result lines (see
    `railgun_policy.evaluation.cli`)."""
    from .evaluation import cli

    p = sub.add_parser("solve", help="solve MAPF instances with LaCAM, PIBT, greedy or a learned policy",
                       description="Solve MAPF instances; one JSON line per instance (POGEMA metrics), resumable.")
    cli.add_solve_arguments(p)
    p.set_defaults(func=cli.solve_main)


def add_render_parser(sub) -> None:
    """``railgun render``: animate a Kei18-format paths file (see `railgun_policy.animate`)."""
    from . import animate

    _module_command(sub, "render", "write the SVG (or GIF) animation of a Kei18-format paths file", animate)


def add_demo_parser(sub) -> None:
    """``railgun demo``: the main job on a shipped default (see `railgun_policy.demo`)."""
    from . import demo

    p = sub.add_parser("demo", help="solve a warehouse instance with every algorithm, print metrics, write an SVG",
                       description=demo.__doc__)
    demo.add_arguments(p)
    p.set_defaults(func=lambda args: demo.main(args=args))


def add_data_parser(sub) -> None:
    """``railgun data generate`` / ``dagger``: expert datasets and on-policy rounds (`railgun_policy.data`)."""
    from .data import generate

    p = sub.add_parser("data", help="expert training data")
    data_sub = p.add_subparsers(dest="data_command", required=True, metavar="ACTION")
    g = data_sub.add_parser("generate", help="generate (or resume) an expert dataset", description=generate.__doc__)
    generate.add_arguments(g)
    g.set_defaults(func=generate.main)
    from .data import dagger

    d = data_sub.add_parser("dagger", help="one on-policy (DAgger) round: expert labels at states the policy visits",
                            description=dagger.__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    dagger.add_arguments(d)
    d.set_defaults(func=dagger.main)


def _module_command(sub, name: str, summary: str, module) -> None:
    """A subcommand whose options are ``module.add_arguments`` and whose entry point is ``module.main``; the
    module's docstring is its description."""
    p = sub.add_parser(name, help=summary, description=module.__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    module.add_arguments(p)
    p.set_defaults(func=module.main)


def add_train_parser(sub) -> None:
    """``railgun train``: supervised training (see `railgun_policy.train`)."""
    from . import train

    from . import training_plot

    _module_command(sub, "train", "train the U-Net on expert data", train)
    _module_command(sub, "plot-log", "draw a training run's loss and accuracy (log.csv) into a PNG", training_plot)
    from . import interpolate

    _module_command(sub, "interpolate", "interpolate the weights of two checkpoints of one network (a model soup)",
                    interpolate)


def add_eval_parser(sub) -> None:
    """``railgun eval`` and ``railgun report`` (see `railgun_policy.evaluation`)."""
    from .evaluation import cli, report

    p = sub.add_parser("eval", help="evaluate algorithms on POGEMA-style suites (results, scores, tables, plots)",
                       description=cli.EVAL_DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    cli.add_eval_arguments(p)
    p.set_defaults(func=cli.eval_main)
    r = sub.add_parser("report", help="rebuild summary, scores and plots from an eval folder")
    report.add_report_arguments(r)
    r.set_defaults(func=report.report_main)


def add_rl_parsers(sub) -> None:
    """``railgun finetune`` (SB3 PPO on the U-Net), ``railgun finetune-group`` (group-relative policy gradient
    through the shield) and ``railgun train-decentralized`` (see `railgun_policy.rl`)."""
    from .rl import decentralized, finetune, group

    _module_command(sub, "finetune", "fine-tune a policy checkpoint with PPO (stable-baselines3)", finetune)
    _module_command(sub, "finetune-group", "fine-tune a policy checkpoint by group-relative policy gradient "
                    "through the shield", group)
    _module_command(sub, "train-decentralized", "train the parameter-shared decentralized PPO baseline", decentralized)


SUBCOMMANDS = [add_demo_parser, add_solve_parser, add_render_parser, add_data_parser, add_train_parser,
               add_eval_parser, add_rl_parsers]


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    parser = argparse.ArgumentParser(prog="railgun", description="railgun: learned and classical MAPF")
    parser.add_argument("--debug", action="store_true",
                        help="show the full traceback of an error (also: environment variable RAILGUN_DEBUG=1)")
    parser.add_argument("--version", action="version", version=f"railgun {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in SUBCOMMANDS:
        add(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``railgun`` console script."""
    from .errors import run_reporting_errors

    args = build_parser().parse_args(argv)
    command = " ".join(v for v in (args.command, getattr(args, "data_command", None)) if v)
    return run_reporting_errors(command, lambda: args.func(args), debug=args.debug)


if __name__ == "__main__":
    sys.exit(main())
