"""``python -m experiments export``: the designed controllers as FMUs, the closed loops as SSP.

For every controller of an experiment (after its design, made as a run makes it), writes::

    OUT/<experiment>/<controller>.fmu          FMI 2.0 Co-Simulation, C sources inside
    OUT/<experiment>/<controller>-fmi3.fmu     FMI 3.0 Co-Simulation
    OUT/<experiment>/<controller>__<scenario>.ssp   plant + controller, per scenario
    OUT/<experiment>/export.json               per controller: name, kind, files, inputs,
                                               outputs, sample period, SSP files; and the
                                               controllers that could not be exported, why

``<controller>`` and ``<scenario>`` are the names reduced to letters, digits, '-', '.' and '_'.
The controller FMU is a sampled model of the glue in ``plants/fmi`` (``fmu_sampled.c``: it
latches its inputs when initialization ends, takes sample 0 on them in the first doStep, then
one sample every ``dt`` on the inputs of the step), built from the C in ``designs/c`` and one
variable table per kind (:mod:`experiments.export.tables`).
"""

from __future__ import annotations

import concurrent.futures as cf
import json
import os
import re
import time
from pathlib import Path
from typing import Callable

from experiments.config import ExperimentConfig, base_run

__all__ = ["export_experiment", "slug"]


def slug(name: str) -> str:
    """A file-name and C-identifier friendly form of a controller or scenario name."""
    s = re.sub(r"[^A-Za-z0-9.\-]+", "_", name).strip("_") or "unnamed"
    return s


def _identifier(name: str) -> str:
    s = re.sub(r"[^A-Za-z0-9]+", "_", name).strip("_") or "controller"
    return s if not s[0].isdigit() else f"C_{s}"


def _design(config: ExperimentConfig, controller, scenario):
    """The built controller and its design context, as a run of this controller makes them."""
    from experiments.execute import design_context
    from experiments.registry import KINDS

    run = base_run(config, controller, scenario, config.seeds[0])
    ctx = design_context(run, str(config.plant.fmu))
    return KINDS[controller.kind].factory(ctx, controller.params), ctx, run


def _plant_variables(fmu: Path) -> tuple[set[str], set[str], dict[str, float]]:
    """(every variable name, the outputs, the declared start value of each real scalar that has one)."""
    from fmpy import read_model_description

    md = read_model_description(str(fmu), validate=False)
    names, outputs, starts = set(), set(), {}
    for v in md.modelVariables:
        names.add(v.name)
        if v.causality == "output":
            outputs.add(v.name)
        if not v.dimensions and v.start is not None:
            try:
                starts[v.name] = float(v.start)
            except (TypeError, ValueError):
                pass
    return names, outputs, starts


def _outputs_at(config: ExperimentConfig, run: dict, names: tuple[str, ...]) -> dict[str, float]:
    """The plant FMU's values of the outputs ``names`` at the run's initial state (its
    Co-Simulation instance set up as a run sets it up, read before the first step)."""
    from cosim import FmuPlant
    from plants.problem import problem_from_run

    if not names:
        return {}
    iface = problem_from_run(run, config.plant.fmu).plant
    plant = FmuPlant.from_interface(str(config.plant.fmu), iface, outputs=tuple(names))
    try:
        plant.reset(x0=[float(run["scenario"]["x0"][s]) for s in iface.states], parameters=run["plant"]["parameters"],
                    start_time=0.0, inputs=list(iface.u_op) + [0.0] * len(iface.disturbance_inputs))
        vals = plant.hot_path().read()
        return {n: float(vals[i]) for n, i in zip(plant.output_names, plant.output_index)}
    finally:
        plant.close()


def export_experiment(config: ExperimentConfig, out: str | os.PathLike, *, jobs: int | None = None,
                      log: Callable[[str], None] = lambda s: None) -> dict:
    """Export every controller of ``config`` into ``out/<name>/``; returns the export.json content.

    A controller whose kind cannot be exported (or whose design fails) is listed under
    ``"skipped"`` with its reason; the others are exported all the same. A scenario whose
    initial state an SSP cannot set (a plant without ``<state>0`` parameters, a controller
    measuring outputs that are not states) gets no SSP; ``"ssp_skipped"`` says why.
    """
    from plants.build import build_model
    from plants.variables import make_table

    from experiments.export.ssp import SspComponent, write_ssp
    from experiments.export.tables import C_DIR, controller_groups, not_exported

    wall = time.perf_counter()
    folder = Path(out) / config.name
    folder.mkdir(parents=True, exist_ok=True)
    plant_fmu = Path(config.plant.fmu)
    plant_vars, plant_outputs, plant_starts = _plant_variables(plant_fmu)
    states = tuple(config.plant.states)
    skipped, planned = [], []
    for c in config.controllers:
        reason = not_exported(c.kind, dict(c.params))
        if reason:
            skipped.append({"name": c.name, "kind": c.kind, "reason": reason})
            log(f"{config.name}: {c.name} ({c.kind}): {reason}")
            continue
        try:
            built, ctx, run = _design(config, c, config.scenarios[0])
            measured = tuple(built.measured)
            g = controller_groups(c.kind, built, ctx, measured, config.plant.input, dict(c.params))
            ident = _identifier(c.name)
            table = make_table(f"{config.source}: controller {c.name!r}",
                               {"identifier": ident, "kind": "sampled", "description": f"{c.name}: {g.description}",
                                "author": "cartpole-cosim", "version": "1.0.0", "sources": list(g.sources),
                                "sample_period": "dt"},
                               g.groups, C_DIR, constants=g.constants, work_size=g.work_size, includes=g.includes,
                               default_step=config.comm_step, default_stop=config.duration)
        except ValueError as exc:
            skipped.append({"name": c.name, "kind": c.kind, "reason": str(exc)})
            log(f"{config.name}: {c.name} ({c.kind}): not exported: {exc}")
            continue
        planned.append((c, g, table, slug(c.name)))

    def build(item, version):
        _, _, table, name = item
        return build_model(table, folder, version, name if version == 2 else f"{name}-fmi3")

    with cf.ThreadPoolExecutor(max_workers=jobs or os.cpu_count() or 2) as pool:
        futures = {(i, v): pool.submit(build, item, v) for i, item in enumerate(planned) for v in (2, 3)}
        fmus = {key: f.result() for key, f in futures.items()}

    entries = []
    for i, (c, g, table, name) in enumerate(planned):
        ssps, ssp_skipped = {}, {}
        for sc in config.scenarios:
            run = base_run(config, c, sc, config.seeds[0])
            plant_params = dict(run["plant"]["parameters"])
            x0 = run["scenario"]["x0"]
            # the initial state: the plant's <state>0 parameters (SSP engines set parameters and
            # inputs only: libcosim ignores a parameter set's value for any other variable)
            plant_params.update({f"{s}0": float(x0[s]) for s in states if f"{s}0" in plant_vars})
            missing = [s for s in states if f"{s}0" not in plant_vars and x0[s] != plant_starts.get(s, 0.0)]
            unexposed = [n for n in g.inputs if n not in plant_outputs]
            if missing or unexposed:
                reason = (f"the plant FMU has no initial-state parameters for {missing} (<state>0), and an "
                          "SSP sets no start value of a state" if missing else
                          f"the plant FMU does not expose {unexposed} as outputs, so an SSP cannot connect them "
                          "(they are local variables or states of the FMU)")
                ssp_skipped[sc.name] = f"no SSP: {reason}"
                log(f"{config.name}: {c.name}: scenario {sc.name!r}: no SSP: {reason}")
                continue
            ref_start = next(float(v["start"]) for v in g.groups["inputs"] if v["name"] == "ref")
            ref0 = next((v for t, v in reversed(sc.setpoints) if t <= 0.0), ref_start)
            at_x0 = _outputs_at(config, run, tuple(n for n in g.inputs if n not in x0))
            ctrl_start = {n: float(x0[n]) if n in x0 else at_x0[n] for n in g.inputs}
            ctrl_start["ref"] = float(ref0)
            components = [
                # the plant's connectors: its states that it exposes as outputs, and what the controller reads
                SspComponent("plant", plant_fmu, inputs=(config.plant.input,),
                             outputs=tuple(dict.fromkeys([n for n in states if n in plant_outputs] + list(g.inputs))),
                             parameters=plant_params),
                # only connected inputs are connectors: fmpy's runner (0.3.32) wires an unconnected
                # input connector to the source of the connection before it; ref is set by its binding
                SspComponent("controller", fmus[(i, 2)], inputs=g.inputs, outputs=(g.output,),
                             parameters=ctrl_start),
            ]
            connections = [("controller", g.output, "plant", config.plant.input)]
            connections += [("plant", n, "controller", n) for n in g.inputs]
            target = folder / f"{name}__{slug(sc.name)}.ssp"
            write_ssp(target, f"{config.name} {c.name} {sc.name}", components, connections, 0.0,
                      config.duration, config.comm_step)
            ssps[sc.name] = str(target)
        entries.append({
            "name": c.name, "kind": c.kind, "fmu": str(fmus[(i, 2)]), "fmu3": str(fmus[(i, 3)]),
            "model_identifier": table.identifier, "inputs": list(g.inputs) + ["ref"], "outputs": [g.output],
            "sample_period": g.sample_period, "parameters": len(table.parameters), "ssp": ssps,
            "ssp_skipped": ssp_skipped,
        })
        log(f"{config.name}: {c.name} ({c.kind}) -> {fmus[(i, 2)].name}, {fmus[(i, 3)].name}, {len(ssps)} SSP")
    manifest = {
        "experiment": config.name, "source": config.source, "plant_fmu": str(plant_fmu),
        "comm_step": config.comm_step, "duration": config.duration, "controllers": entries,
        "skipped": skipped, "wall_time_s": time.perf_counter() - wall,
    }
    (folder / "export.json").write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8")
    return manifest
