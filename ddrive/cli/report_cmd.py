"""``ddrive report``: the paper's tables and figures from a store."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ddrive.cli.run_cmd import DEFAULT_STORE, JsonOption, StoreOption


def report(
    store: StoreOption = DEFAULT_STORE,
    out: Annotated[Path | None, typer.Option(help="Output folder for report.md, report.html and the figures (default: <store>/report).")] = None,
    where: Annotated[list[str] | None, typer.Option(metavar="KEY=VALUE", help="Keep only tests with KEY=VALUE (input, cost, noise, delta, seed, profile); repeat it, values of one key are OR-ed.")] = None,
    focus: Annotated[str | None, typer.Option(metavar="INPUT,COST,NOISE,DELTA", help="The configuration of Fig. 5–7, e.g. U,c8,gaussian,0.8 (U or Omega, c1 … c8, gaussian or ou, 0.8, 1.0 or 1.2); the store's runs must have it. Default: the paper's U,c8,gaussian,0.8 if they have it, else the first configuration they have.", show_default=False)] = None,
    controller: Annotated[str, typer.Option(help="The classical reference controller shown beside the learned policies.")] = "aicardi",
    recipes: Annotated[bool, typer.Option("--recipes", help="Compare recipes instead: recipes.md with success, indicators and training cost per recipe beside the reference controller, learning curves and the best trajectories.")] = False,
    rewards: Annotated[bool, typer.Option("--rewards", help="A reward study instead: rewards.md ranks the costs of each recipe by the IQM of their runs' success (held-out nominal starts where every run has a robustness suite, else validation), with bootstrap intervals and P(A beats B) for every pair of costs.")] = False,
    sim_gap: Annotated[bool, typer.Option("--sim-gap", help="The sim-to-sim gap instead: sim-gap.md with each robustness scenario's success and J̄_xy in the kinematic simulator and in MuJoCo, of every run that ran the suite in both (ddrive eval RUN --suite robustness, and again with --sim mujoco), the gap paired seed by seed with Holm's correction, beside the controller in both.")] = False,
    league: Annotated[bool, typer.Option("--league", help="The parking league instead: the store's runs of --recipe on --robot, judged as their ONNX export, against the controllers aicardi, graceful, mppi and nmpc on every robustness scenario from the same starts and noise; success, time to goal, final errors, J̄_xy, J̄_qk, action smoothness and the compute per decision (ONNX, C export, controllers). Writes <out>/tables and league.md from them (docs/league.md).")] = False,
    robot: Annotated[str, typer.Option(help="With --league: the robot preset (paper or turtlebot3-burger).")] = "paper",
    recipe: Annotated[str, typer.Option(help="With --league: the recipe whose runs play (its seeds and input types as the store has them).")] = "recommended",
    tests: Annotated[int, typer.Option(help="With --league: tests per scenario of each competitor, from 1 to 32,000 (each one batched rollout in memory, about 3 GB at most).")] = 1000,
    controller_tests: Annotated[list[str] | None, typer.Option(metavar="NAME=N", help="With --league: another test count for one controller, e.g. nmpc=200 (an NLP per test per decision); repeat it. The report shows every row's count.", show_default=False)] = None,
    sim: Annotated[str, typer.Option(help="With --league: the simulator, kinematic or mujoco.")] = "kinematic",
    held_out: Annotated[bool, typer.Option("--held-out", help="Judge the store's recipe on held-out starts instead: needs --suite-seed (the robustness suite run with ddrive eval --suite-seed); writes <out>/tables (the tests, Parquet) and report.md from them, per engine, beside the controller.")] = False,
    suite_seed: Annotated[int | None, typer.Option(help="With --held-out: the suite seed of the held-out starts, from 0 to 2^63 − 1 and not the default 20261216.", show_default=False)] = None,
    tables: Annotated[bool, typer.Option("--tables", help="Commit what the report rests on: write <out>/tables (every run's record, the tables and validation paths the report reads, Parquet with zstd, and a manifest with their checksums), then build the report from those tables alone, so that ddrive report --from <out> rebuilds it byte for byte. For the paper's report, --recipes, --rewards and --sim-gap (--held-out always writes its tables).")] = False,
    from_folder: Annotated[Path | None, typer.Option("--from", metavar="FOLDER", help="Rebuild a report from the tables committed in FOLDER/tables alone (written by --tables or --held-out), without a store or any training, e.g. docs/results/held-out; writes into --out, default FOLDER.", show_default=False)] = None,
    json_output: JsonOption = False,
) -> None:
    """Rebuild the paper's Tables 4–7, claims and Figures 2–8 from every validated run of a store."""
    from ddrive.cli.common import print_json, stderr_console
    from ddrive.errors import ConfigError
    from ddrive.report.build import build_report
    from ddrive.store.files import Store

    if sum((recipes, rewards, sim_gap, held_out, league, from_folder is not None)) > 1:
        raise ConfigError("--recipes, --rewards, --sim-gap, --held-out, --league and --from are different reports; choose one")
    if league:
        if tables or where or focus or controller != "aicardi":
            raise ConfigError("--league plays every controller and writes its tables anyway; --tables, --where, --focus and --controller are for the other reports")
        _league(store, out, robot, recipe, tests, controller_tests or [], sim, suite_seed, json_output)
        return
    if (robot, recipe, tests, sim) != ("paper", "recommended", 1000, "kinematic") or controller_tests:
        raise ConfigError("--robot, --recipe, --tests, --controller-tests and --sim set up the league: give --league too")
    if tables and (held_out or from_folder is not None):
        raise ConfigError("--tables publishes a report built from a store; --held-out writes its tables anyway and --from reads them")
    if (held_out or from_folder is not None) and where:
        raise ConfigError("--where filters the paper's report; --held-out and --from take every test of their tables")
    if suite_seed is not None and not (held_out or league):
        raise ConfigError("--suite-seed picks the held-out starts of --held-out (or the league's starts): give --held-out or --league too")
    if from_folder is not None:
        from ddrive.report import league as league_report
        from ddrive.report.held_out import build_from, is_held_out
        from ddrive.report.published import rebuild

        if league_report.is_league(from_folder):
            rebuilt = league_report.build_from(from_folder, out)
            what = f"The league of the {rebuilt['robot']} robot"
        elif is_held_out(from_folder):
            rebuilt = build_from(from_folder, out)
            what = f"Held-out report of {', '.join(rebuilt['recipes'])}"
        else:
            rebuilt = rebuild(from_folder, out)
            what = f"The {rebuilt['report']} report"
        if json_output:
            print_json(rebuilt)
        else:
            stderr_console.print(f"{what} rebuilt from {from_folder / 'tables'} → {out or from_folder}", markup=False)
        return
    if tables:
        from ddrive.report.published import publish

        if out is None:
            raise ConfigError("--tables writes a folder to commit: give it with --out")
        kind = "rewards" if rewards else "recipes" if recipes else "sim-gap" if sim_gap else "paper"
        shown_out = str(out) if not out.is_absolute() else "OUT"  # no machine paths in a report
        from ddrive.report.build import parse_focus

        shown_focus = ",".join(str(v) for v in parse_focus(focus).values()) if focus else ""
        options = {"folder": shown_out, "controller": controller} | ({"focus": shown_focus, "where": ",".join(where or [])} if kind == "paper" else {})
        flags = {"rewards": " --rewards", "recipes": " --recipes", "sim-gap": " --sim-gap", "paper": ""}[kind]
        extra = (f" --focus {shown_focus}" if focus else "") + "".join(f" --where {w}" for w in where or []) if kind == "paper" else ""
        command = f"ddrive report{flags} --tables --controller {controller}{extra} --store STORE --out {shown_out}"
        published = publish(Store(store), out, kind, options, command)
        if json_output:
            print_json(published)
        else:
            stderr_console.print(f"The {kind} report and the tables it rests on → {out} (rebuild it with ddrive report --from {shown_out})", markup=False)
        return
    if held_out:
        from ddrive.evaluate.suites import check_suite_seed
        from ddrive.report.held_out import build_from, export_tables

        if suite_seed is None:
            raise ConfigError("--held-out needs --suite-seed: the seed of the held-out starts its runs were tested on")
        root = Store(store)
        target = out or root.folder("report")
        shown_out = "STORE/report" if out is None else str(out) if not out.is_absolute() else "OUT"  # no machine paths in a report
        command = f"ddrive report --held-out --suite-seed {check_suite_seed(suite_seed)} --controller {controller} --store STORE --out {shown_out}"
        export_tables(root, target, suite_seed, [command], controller)
        judged = build_from(target)
        if json_output:
            print_json(judged)
        else:
            stderr_console.print(f"Held-out report of {', '.join(judged['recipes'])} at suite seed {suite_seed} → {target / 'report.md'} (tables in {target / 'tables'})", markup=False)
        return
    if rewards:
        from ddrive.report.reward_study import build_reward_report

        root = Store(store)
        target = out or root.folder("report")
        study = build_reward_report(root, target)
        if json_output:
            print_json(study)
        else:
            recipes_found = len({s["recipe"] for s in study["sections"]})
            stderr_console.print(f"Reward study of {recipes_found} recipe(s), each over all input types and each alone → {target / 'rewards.md'}")
        return
    if sim_gap:
        from ddrive.report.sim_gap import build_sim_gap_report

        root = Store(store)
        target = out or root.folder("report")
        gap = build_sim_gap_report(root, target, controller)
        if json_output:
            print_json(gap)
        else:
            stderr_console.print(f"Sim-to-sim gap of {sum(len(s['runs']) for s in gap['sections'])} runs in {len(gap['sections'])} group(s) → {target / 'sim-gap.md'}")
        return
    if recipes:
        from ddrive.report.recipe_study import build_recipe_report

        root = Store(store)
        target = out or root.folder("report")
        summary = build_recipe_report(root, target, controller)
        if json_output:
            print_json(summary)
        else:
            stderr_console.print(f"Recipe comparison of {len(summary['rows'])} configurations → {target / 'recipes.md'}")
        return
    from ddrive.report.build import parse_focus

    focus_config = parse_focus(focus) if focus else None
    root = Store(store)
    result = build_report(root, out or root.folder("report"), where or [], focus_config, controller)
    if json_output:
        print_json(result.to_dict())
        return
    from collections import Counter

    verdicts = Counter(c.verdict for c in result.claims)
    tally = ", ".join(f"{n} {v}" for v, n in sorted(verdicts.items()))
    stderr_console.print(f"Report of {result.n_runs} runs ({result.n_tests} tests), {len(result.claims)} claims: {tally} → {result.markdown}, {result.html}")


def _league(store: Path, out: Path | None, robot: str, recipe: str, tests: int, controller_tests: list[str], sim: str, suite_seed: int | None, json_output: bool) -> None:
    """``ddrive report --league``: run the league into ``out/tables`` and build league.md from them."""
    from ddrive.cli.common import print_json, stderr_console
    from ddrive.cli.eval_cmd import parse_settings
    from ddrive.errors import ConfigError
    from ddrive.evaluate.suites import SUITE_SEED, check_suite_seed
    from ddrive.report.league import build_from, export_tables
    from ddrive.store.files import Store

    counts = {}
    for name, text in parse_settings(controller_tests).items():
        if not (text.isascii() and text.isdigit()):
            raise ConfigError(f"--controller-tests {name} takes a whole number of tests, got {text!r}")
        counts[name] = int(text)
    if out is None:
        raise ConfigError("--league writes a folder of tables and its report: give it with --out")
    from ddrive.report.league import check_recipe

    check_recipe(recipe)
    seed = SUITE_SEED if suite_seed is None else check_suite_seed(suite_seed)
    shown_out = str(out) if not out.is_absolute() else "OUT"  # no machine paths in a report
    command = (f"ddrive report --league --robot {robot}" + (f" --recipe {recipe}" if recipe != "recommended" else "") + f" --tests {tests}" + "".join(f" --controller-tests {k}={v}" for k, v in counts.items())
               + (f" --sim {sim}" if sim != "kinematic" else "") + (f" --suite-seed {seed}" if seed != SUITE_SEED else "") + f" --store STORE --out {shown_out}")
    with stderr_console.status("the league") as status:
        export_tables(Store(store), out, robot, 1.0, tests, counts, recipe=recipe, sim=sim, seed=seed, commands=[command], progress=lambda text: status.update(f"the league: {text}"))
    result = build_from(out)
    if json_output:
        print_json(result)
    else:
        stderr_console.print(f"The league of the {robot} robot → {out / 'league.md'} (tables in {out / 'tables'}; rebuild it with ddrive report --from {shown_out})", markup=False)
