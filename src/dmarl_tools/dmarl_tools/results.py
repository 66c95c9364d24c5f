"""`dmarl results`: regenerate docs/results.md and its figures from the shipped checkpoints and logs.

Table I (the paper's rows beside ours) on the 25 test maps, the baselines' rows, the same table on further map
families (denser obstacles, clustered starts, rooms), Fig. 4a (training reward curves), Fig. 4b (box plots of
steps to 90 %) and Fig. 5 (final map, each agent's trajectory and the cells it received by communication, per
case, on one test map). Every number comes from a run made by this command.
"""

import csv
import json
import time
from pathlib import Path

import numpy as np

from dmarl_core.cells import FREE, UNKNOWN
from dmarl_core.config import EVAL_HORIZON, EnvConfig
from dmarl_core.fileio import atomic_write, atomic_write_json
from dmarl_sim.baselines import COMPARABLE_BASELINES, REFERENCE_BASELINES, Baseline
from dmarl_sim.evaluation import evaluate, public, table
from dmarl_sim.testmaps import EVAL_SETS, STUDY_SETS, TESTSET_SIZE, MapCase, eval_set_maps, load_testset
from dmarl_train.named_policies import native_config
from dmarl_train.teacher import Teacher
from dmarl_train.workers import EvalJob, LocalPool, evaluate_jobs

from .compare import compare_runs

PAPER_TABLE_I = {  # Table I of the paper: n_steps mean/std, J mean/std, IG mean/std, robustness
    1: (588.75, 189.79, 0.26, 0.10, 365.50, 61.87, 0.48),
    2: (453.25, 204.78, 0.27, 0.05, 573.67, 149.16, 0.64),
    3: (462.29, 187.19, 0.24, 0.04, 701.50, None, 0.92),
    4: (416.39, 160.31, 0.25, 0.04, 445.23, 216.11, 0.92),
}


def shipped(models: Path, frontier: bool) -> dict[str, Path]:
    """The model folders of `models` of one action space (frontier targets, or the paper's primitive actions), as
    their config.json says, by name (a family's seed 0, named without a suffix, before its other seeds)."""
    out = {}
    for config in sorted(models.glob("*/config.json")):
        meta = json.loads(config.read_text())
        if (meta.get("action_space") == "frontier") == frontier:
            out[config.parent.name] = config.parent
    return out


def trained(meta: dict) -> dict:
    """A model's training record: seed, iterations and wall-clock (config.json `train`; a model trained with the
    sectioned TrainConfig keeps its seed under `run`)."""
    train = meta["train"]
    return {"seed": train.get("run", train)["seed"], "iterations": train["iterations"],
            "wall_clock_s": train["wall_clock_s"]}


def paper_cases(models: Path) -> dict[int, str]:
    """{reward case of the paper (1-4): the first primitive model trained on it}: Table I's rows, Figs. 4 and 5."""
    out: dict[int, str] = {}
    for name, folder in shipped(models, frontier=False).items():
        case = json.loads((folder / "config.json").read_text())["env"]["reward_case"]
        if case in PAPER_TABLE_I:
            out.setdefault(case, name)
    return dict(sorted(out.items()))


def study_jobs(models: Path, cases: list[MapCase], cfg_overrides: dict, record: int | None = 0,
               baselines: tuple[str, ...] = COMPARABLE_BASELINES) -> dict[str, EvalJob]:
    """The paper's models (each in its own world) and the baselines on `cases`, with the overrides."""
    jobs = {name: EvalJob(str(path), native_config(str(path)).replace(horizon=EVAL_HORIZON, **cfg_overrides), cases,
                          record) for name, path in shipped(models, frontier=False).items()}
    jobs.update({name: EvalJob(name, EnvConfig(horizon=EVAL_HORIZON, **cfg_overrides), cases, record)
                 for name in baselines})
    return jobs


def run_groups(pool, groups: dict[str, dict[str, EvalJob]]) -> dict[str, dict[str, dict]]:
    """Every job of every group in one batch on the pool (`evaluate_jobs`: policies and maps across its
    workers), the results in the groups' shape."""
    flat = [(g, name, job) for g, jobs in groups.items() for name, job in jobs.items()]
    results = evaluate_jobs(pool, [job for _, _, job in flat])
    out: dict[str, dict[str, dict]] = {g: {} for g in groups}
    for (g, name, _), result in zip(flat, results):
        out[g][name] = result
    return out


def fig4a(models: Path, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6))
    for name in paper_cases(models).values():
        log = models / name / "logs" / "metrics.csv"
        if not log.exists():
            continue
        rows = list(csv.DictReader(log.open()))
        x = np.array([float(r["charts/env_steps"]) for r in rows])
        y = np.array([float(r["charts/episode_reward"]) for r in rows])
        k = 10
        smooth = np.convolve(y, np.ones(k) / k, mode="valid") if len(y) >= k else y
        ax.plot(x[len(x) - len(smooth):], smooth, label=name)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("episode reward (mean over agents, 10-it. mean)")
    ax.set_title("Fig. 4a: training reward")
    if ax.lines:  # no curve without a model's training log
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def fig4b(results: dict[str, dict], cases: list[str], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [n for n in [*cases, "frontier", "minpos"] if n in results]
    fig, ax = plt.subplots(figsize=(6, 3.6))
    ax.boxplot([results[n]["n_steps"]["per_map"] for n in names], tick_labels=names)
    ax.set_ylabel(f"steps to 90 % (failures at {EVAL_HORIZON})")
    ax.set_title("Fig. 4b: steps on the 25 test maps")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def fig5(results: dict[str, dict], cases: list[str], path: Path) -> None:
    """Per case: final team map, each agent's trajectory over its own local map, cells received by comm."""
    from dmarl_sim.render import join, run_panels, save_png

    rows = []
    for name in cases:
        if name not in results:
            continue
        rec = results[name]["_recorded"]
        received = (rec["global_maps"] != UNKNOWN) & (rec["local_maps"] == UNKNOWN)  # known only through comm
        shared = np.where(received.any(0), FREE, UNKNOWN).astype(np.int8)
        rows.append(run_panels(rec["truth"], rec["team_map"], rec["trajectories"], agent_maps=rec["local_maps"],
                               extra_maps=(shared,), scale=4, gap=4))
    if rows:
        save_png(path, join(rows, 6, axis=0))


def write_run_picture(path: Path, result: dict, cell_size: float) -> None:
    """The recorded map of a result: the team map with every trajectory and each agent's own global map,
    labelled (`render.run_figure`; map_server maps' origins are not kept by an evaluation: axes from 0)."""
    from dmarl_sim.render import run_figure, save_png

    rec = result["_recorded"]
    run = next(m for m in result["per_map"] if m["map"] == rec["map"])
    save_png(path, run_figure(rec["truth"], rec["team_map"], rec["trajectories"], rec.get("global_maps"), cell_size,
                              title=f"{rec['map']}: {result['policy']}, {run['n_steps']} steps"))


def baseline_report(out: Path, maps: int, log=print) -> str:
    """Every baseline on the first `maps` test maps: JSON and a picture each, and the Table-I text table."""
    cfg = EnvConfig(horizon=EVAL_HORIZON)
    cases = load_testset(limit=maps)
    out.mkdir(parents=True, exist_ok=True)
    results = []
    from dmarl_train.teacher import STRONGEST_RULE, strongest_rule

    for name in (*COMPARABLE_BASELINES, STRONGEST_RULE, *REFERENCE_BASELINES):
        policy = strongest_rule(cfg) if name == STRONGEST_RULE else Baseline(name, seed=0)
        result = evaluate(policy, cfg, cases)
        results.append(result)
        atomic_write_json(out / f"baseline_{name}.json", public(result))
        write_run_picture(out / f"baseline_{name}_{cases[0].name}.png", result, cfg.cell_size)
        log(f"{name}: mean steps {result['n_steps']['mean']:.1f}, robustness {result['robustness']:.2f}")
    text = table(results)
    atomic_write(out / "baselines_table.txt", (text + "\n").encode())
    log(f"\n{text}\n(reference only, free sharing: {', '.join(REFERENCE_BASELINES)})")
    log(f"wrote {out}/baselines_table.txt, baseline_*.json and baseline_*_{cases[0].name}.png")
    return text


def make_results(models: Path = Path("models"), docs: Path = Path("docs"), maps: int = TESTSET_SIZE,
                 baselines: tuple[str, ...] = COMPARABLE_BASELINES, pool=None) -> Path:
    """docs/results.md (all but the frontier section, which is kept), results.json and the figures, from the
    models of `models` and `baselines` on the first `maps` test maps and maps of each evaluation set; every
    evaluation on `pool`'s workers (default: this process)."""
    start = time.perf_counter()
    fig_dir = docs / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    groups = {"test": study_jobs(models, load_testset(limit=maps), {}, baselines=baselines)}
    groups.update({name: study_jobs(models, eval_set_maps(name, maps), EVAL_SETS[name][0], record=None,
                                    baselines=baselines) for name in STUDY_SETS})
    ran = run_groups(pool or LocalPool(), groups)
    test = ran.pop("test")
    families = ran
    fig4a(models, fig_dir / "fig4a_training_reward.png")
    cases = list(paper_cases(models).values())
    fig4b(test, cases, fig_dir / "fig4b_steps_boxplot.png")
    fig5(test, cases, fig_dir / "fig5_case_runs_map00.png")
    atomic_write_json(docs / "results.json", {
        "test": {k: brief(v) for k, v in test.items()},
        "families": {f: {k: brief(v) for k, v in r.items()} for f, r in families.items()},
    })
    lines = ["# Results: the paper's study reproduced", "",
             "Regenerated by `.venv/bin/dmarl results --main-only` from the checkpoints in `models/` and their logs "
             f"(this run took {time.perf_counter() - start:.0f} s). Evaluation: sampled actions, seed 0 (the "
             f"deployed agents' mode), horizon {EVAL_HORIZON}, a map not explored to 90 % counts {EVAL_HORIZON} in the "
             "mean.", "",
             f"## Table I on our {maps} test maps", ""]
    ours = table(list(test.values()), [f"ours, {n}" if n.startswith("case") else f"baseline, {n}" for n in test],
                 markdown=True).split("\n")
    paper = [f"| paper, study case {k} | {p[0]} | {p[1]} | {p[2]} | {p[3]} | {p[4]} | "
             f"{'–' if p[5] is None else p[5]} | {p[6]} |" for k, p in PAPER_TABLE_I.items()]
    lines += ours[:2] + paper + ours[2:]
    for fam in STUDY_SETS:
        lines += ["", f"## Map family `{fam}`: {EVAL_SETS[fam][1]} ({maps} generated maps, none used in training)", "",
                  table(list(families[fam].values()), list(families[fam]), markdown=True)]
    lines += ["", "## Figures", "", "![Fig. 4a](figures/fig4a_training_reward.png)", "",
              "![Fig. 4b](figures/fig4b_steps_boxplot.png)", "",
              "Fig. 5: per case (rows 1–4), the team map with every trajectory, then agents 0–3 (own local map and "
              "trajectory), then the cells agents knew only through communication (white).", "",
              "![Fig. 5](figures/fig5_case_runs_map00.png)", ""]
    lines += ["Which of the paper's claims hold, and why: `docs/results_discussion.md`.", ""]
    out = docs / "results.md"
    old = out.read_text() if out.exists() else ""
    if FRONTIER_BEGIN in old and FRONTIER_END in old:  # the frontier section has its own run: keep it
        lines += [FRONTIER_BEGIN + old.split(FRONTIER_BEGIN, 1)[1].split(FRONTIER_END, 1)[0] + FRONTIER_END, ""]
    atomic_write(out, "\n".join(lines).encode())
    return out


def brief(r: dict) -> dict:
    """A result without its per-step coverage curves (megabytes of them): what docs/*.json keep."""
    return {k: v for k, v in public(r).items() if k != "coverage_curves"}


FRONTIER_BEGIN, FRONTIER_END = "<!-- frontier:begin -->", "<!-- frontier:end -->"
TRANSFER_SETTINGS = ((8, 100, 2000, 10), (2, 50, 1000, 25))  # (agents, grid size, horizon, maps)
PAIRED_MAPS = 100  # maps of the `paired` set each frontier model is compared with minpos-gain on


def frontier_report(models: Path = Path("models"), docs: Path = Path("docs"), maps: int = TESTSET_SIZE,
                    transfer_settings: tuple[tuple[int, int, int, int], ...] = TRANSFER_SETTINGS,
                    horizon: int = EVAL_HORIZON, paired_maps: int = PAIRED_MAPS, pool=None) -> Path:
    """Learned frontier selection against MinPos and nearest frontier, each comparison in this one run: the first
    `maps` test maps, as many maps of each evaluation set, other teams and map sizes (same checkpoint;
    `transfer_settings`), comm masked out, and each model paired with minpos-gain on `paired_maps` maps; every
    evaluation on `pool`'s workers (default: this process). Writes docs/results_frontier.json and the section
    between FRONTIER_BEGIN and FRONTIER_END of docs/results.md (the rest of the page is kept)."""
    start = time.perf_counter()
    seeds = list(shipped(models, frontier=True))  # the first (a family's seed 0) also runs the transfer settings
    if not seeds:
        raise FileNotFoundError(f"no frontier model in {models} (no config.json with action_space frontier)")
    base = EnvConfig(horizon=horizon)

    def versus(cases, cfg: EnvConfig, names: list[str], baselines=("minpos", "minpos-gain", "frontier")
               ) -> dict[str, EvalJob]:
        jobs = {n: EvalJob(str(models / n), cfg, cases, world=cfg) for n in names}
        jobs.update({b: EvalJob(b, cfg, cases) for b in baselines})
        return jobs

    test_cases = load_testset(limit=maps)
    groups = {"test": versus(test_cases, base, seeds, ("minpos", "minpos-gain", "frontier", "minpos-oracle"))}
    # the warm start's teacher: MinPos over the same candidates, through the same planner
    groups["test"]["teacher (MinPos over the candidates)"] = EvalJob(str(models / seeds[0]), base, test_cases,
                                                                    world=base, teacher=Teacher())
    primitive = paper_cases(models).get(4)  # the paper's action space beside them
    if primitive is not None:
        folder = str(models / primitive)
        groups["test"][primitive] = EvalJob(folder, native_config(folder).replace(horizon=horizon), test_cases)
    groups["no_comm"] = {n: EvalJob(str(models / n), base, test_cases, world=base, options={"allow_comm": False})
                         for n in seeds}
    for f in STUDY_SETS:
        cfg = base.replace(**EVAL_SETS[f][0])
        groups[f"family {f}"] = versus(eval_set_maps(f, maps, base), cfg, seeds)
    for agents, size, steps, count in transfer_settings:
        cfg = base.replace(num_agents=agents, grid_size=size, horizon=steps)
        groups[f"{agents} agents, {size} x {size}, horizon {steps}, {count} maps"] = versus(
            eval_set_maps("rect", count, cfg), cfg, seeds[:1])
    paired_cases = eval_set_maps("paired", paired_maps, base)
    groups["paired"] = {n: EvalJob(str(models / n), base, paired_cases, world=base) for n in seeds}
    groups["paired"]["minpos-gain"] = EvalJob("minpos-gain", base, paired_cases)
    ran = run_groups(pool or LocalPool(), groups)
    test, no_comm = ran.pop("test"), ran.pop("no_comm")
    paired_runs = ran.pop("paired")
    paired_reference = paired_runs.pop("minpos-gain")
    paired = {n: compare_runs(paired_runs[n], paired_reference, base) for n in seeds}
    families = {f: ran.pop(f"family {f}") for f in STUDY_SETS}
    transfer = ran
    walls = {n: trained(json.loads((models / n / "config.json").read_text())) for n in seeds}

    atomic_write_json(docs / "results_frontier.json", {
        "test": {k: brief(v) for k, v in test.items()}, "test_comm_masked": {k: brief(v) for k, v in no_comm.items()},
        "families": {f: {k: brief(v) for k, v in r.items()} for f, r in families.items()},
        "transfer": {s: {k: brief(v) for k, v in r.items()} for s, r in transfer.items()},
        "paired_with_minpos_gain": paired})
    minpos = test["minpos"]["n_steps"]["mean"]
    lines = [FRONTIER_BEGIN, "## Learned frontier selection (`--action-space frontier`) against the heuristics", "",
             "Regenerated by `.venv/bin/dmarl results --frontier-only` "
             f"({time.perf_counter() - start:.0f} s): every comparison below comes from this one run. Frontier models "
             "act greedily (their eval mode), baselines break ties at random (seed 0); a map not explored to 90 % "
             "counts the horizon.", "",
             "Training (docs/training.md): " + "; ".join(
                 f"`{n}` seed {w['seed']}, {w['iterations']} iterations, {w['wall_clock_s'] / 60:.1f} min"
                 for n, w in walls.items()) + ".", "",
             f"### The {maps} test maps (4 agents, 50 x 50, horizon {horizon})", "",
             table(list(test.values()), list(test), markdown=True), "",
             f"MinPos needs {minpos:.1f} steps; 0.9 x MinPos = {0.9 * minpos:.1f}. " + " ".join(
                 f"`{n}`: {test[n]['n_steps']['mean']:.1f} ({test[n]['n_steps']['mean'] / minpos:.2f} x MinPos, "
                 f"robustness {test[n]['robustness']:.2f})." for n in seeds),
             f"The best classic heuristic here, minpos-gain, needs {test['minpos-gain']['n_steps']['mean']:.1f}.", ""]
    lines += [f"### Paired with minpos-gain on {paired_maps} maps of their own (`dmarl compare`)", "",
              f"The test maps' generator on the `paired` stream (never trained or validated on), both policies on "
              f"the same maps and starts; the difference is the model's steps minus minpos-gain's "
              f"({paired_reference['n_steps']['mean']:.1f}), with its 95 % bootstrap interval over maps.", "",
              "| model | steps | robustness | paired difference | 95 % interval | ratio | 95 % interval | maps "
              "better / equal / worse |", "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for n, c in paired.items():
        d = c["paired"]
        lines.append(f"| `{n}` | {c['policy']['n_steps_mean']:.1f} | {c['policy']['robustness']:.2f} | "
                     f"{d['mean_difference']:+.1f} | [{d['difference_interval'][0]:+.1f}, "
                     f"{d['difference_interval'][1]:+.1f}] | {d['ratio_of_means']:.3f} | "
                     f"[{d['ratio_interval'][0]:.3f}, {d['ratio_interval'][1]:.3f}] | "
                     f"{d['maps_better']} / {d['maps_equal']} / {d['maps_worse']} |")
    lines.append("")
    for f, r in families.items():
        lines += [f"### Family `{f}`: {EVAL_SETS[f][1]} ({maps} generated maps)", "",
                  table(list(r.values()), list(r), markdown=True), ""]
    for s, r in transfer.items():
        lines += [f"### {s} (generated `rect` maps; the seed-0 checkpoint)", "",
                  table(list(r.values()), list(r), markdown=True), ""]
    lines += ["### What the comm action buys in this action space (test maps)", "",
              "| model | steps, comm allowed | steps, comm masked | Jaccard allowed | Jaccard masked | comm share |",
              "| --- | --- | --- | --- | --- | --- |"]
    lines += [f"| `{n}` | {test[n]['n_steps']['mean']:.1f} | {no_comm[n]['n_steps']['mean']:.1f} | "
              f"{test[n]['jaccard']['mean']:.2f} | {no_comm[n]['jaccard']['mean']:.2f} | "
              f"{test[n]['action_shares']['comm']:.3f} |" for n in seeds]
    lines += ["", FRONTIER_END]
    section = "\n".join(lines)
    out = docs / "results.md"
    text = out.read_text() if out.exists() else "# Results\n"
    if FRONTIER_BEGIN in text and FRONTIER_END in text:
        head, rest = text.split(FRONTIER_BEGIN, 1)
        text = head + section + rest.split(FRONTIER_END, 1)[1]
    else:
        text = text.rstrip("\n") + "\n\n" + section + "\n"
    atomic_write(out, text.encode())
    return out
