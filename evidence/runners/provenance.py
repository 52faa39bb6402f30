"""``provenance`` runner: environment, software versions, the resolved config, input hashes.

Supports configuration management (CM-01) and process assurance (QA-01): every other
number in the dossier can be tied back to these facts.
"""

from __future__ import annotations

from pathlib import Path

import yaml

from ..pipeline.provenance import platform_facts, software_versions
from .base import Runner, metric, register, table


def _declared_inputs(config) -> dict[str, Path]:
    """Every input file the other configured runners declare, labelled ``stage:label``."""
    from .base import registry

    out: dict[str, Path] = {}
    reg = registry()
    for name in config.run.stages:
        if name == "provenance" or name not in reg:
            continue
        for label, path in reg[name]().input_files(config).items():
            out[f"{name}:{label}"] = Path(path)
    return out


@register
class ProvenanceRunner(Runner):
    name = "provenance"
    version = "1"
    description = "environment, software versions, resolved config and input hashes"
    emits = {"provenance.environment": ("n_inputs", "unhashed_inputs", "seed"), "provenance.config": ()}

    def config_sections(self, config):
        # the config item shows every section, so any change must re-run this stage
        return tuple(sorted(config.sections))

    def input_files(self, config):
        # only existing files: missing ones are reported by run(), not a crash here
        return {k: p for k, p in _declared_inputs(config).items() if p.is_file()}

    def run(self, ctx):
        cfg = ctx.config
        declared = _declared_inputs(cfg)
        rows, unhashed = [], 0
        for label, path in sorted(declared.items()):
            h = ctx.input_hashes.get(label)
            if h is None:
                unhashed += 1
            rows.append([label, str(path), h or "MISSING (not hashed)"])
        sw = software_versions()
        facts = platform_facts()
        ctx.emit(
            id="provenance.environment",
            title="Run environment, software versions and input hashes",
            summary=(f"Produced with evidence {sw['evidence']} on Python {sw['python']}, torch {sw['torch']}, "
                     f"device '{ctx.device}', seed {ctx.seed}. {len(declared)} input file(s) declared by the "
                     f"configured stages, {len(declared) - unhashed} hashed"
                     + (f", {unhashed} missing." if unhashed else ".")
                     + " The config sha256 covers every section with defaults filled in."),
            objectives=["CM-01", "QA-01"],
            metrics={
                "n_inputs": metric(len(declared), "files"),
                "unhashed_inputs": metric(unhashed, "files", higher_is_better=False,
                                          description="declared inputs that could not be hashed (missing)"),
                "seed": metric(ctx.seed, ""),
            },
            tables=[
                table("Software versions", ["package", "version"], sorted(sw.items())),
                table("Machine", ["fact", "value"], sorted(facts.items()) + [["device", ctx.device]]),
                table("Input files", ["input", "path", "sha256"], rows,
                      note="Inputs are the files the configured stages read (datasets, checkpoints)."),
            ],
        )
        text = yaml.safe_dump(cfg.to_dict(), sort_keys=True, default_flow_style=False)
        ctx.emit(
            id="provenance.config",
            title="Resolved configuration",
            summary=(f"The configuration this bundle was produced with, defaults filled in "
                     f"(sha256 {cfg.sha256()}). Stages run: {', '.join(cfg.run.stages)}."),
            objectives=["CM-01", "LM-02"],
            tables=[table("Config sections", ["section", "sha256"],
                          [[s, cfg.section_sha256(s)] for s in sorted(cfg.sections)])],
            text=text,
        )
