"""``meshmark demo``: the whole story on a generated model, offline."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from meshmark.pipeline.cli.common import JSON_OPTION, console, print_json, probability, table


def demo(
    home: Annotated[
        Path | None,
        typer.Option(help="Keep the demo's registry and files here (default: a temporary folder)."),
    ] = None,
    report_path: Annotated[
        Path | None,
        typer.Option(
            "--report",
            metavar="PATH.html",
            help="Write the leak's evidence report here (default: <home>/reports/"
            "found-online.html, or ./meshmark-demo-report.html with a temporary home).",
        ),
    ] = None,
    as_json: Annotated[bool, JSON_OPTION] = False,
) -> None:
    """Generate a model, mark it for 3 owners, leak one copy through an attack, scan it, and
    write the leak's signed evidence report (its path is printed).

    Uses its own registry and signing key (never --db/MESHMARK_DB, never the home's key). Exit 2
    if the leak is not attributed to its owner or the unmarked model matches.
    """
    from meshmark.pipeline.demo import run_demo

    say = (lambda _: None) if as_json else (lambda m: console.print(f"[dim]demo:[/] {m}"))
    report = run_demo(home, report_path=report_path, progress=say)
    if as_json:
        print_json(report.to_dict())
    else:
        _summary(report)
    if not report.ok:
        typer.echo("meshmark: demo: the leaked copy was not attributed to its owner", err=True)
        raise typer.Exit(2)


def _summary(report) -> None:  # noqa: ANN001 - DemoReport, imported lazily
    table(
        f"asset {report.asset_id}: copies issued",
        ("owner", "output", "SNR dB"),
        [(c["owner_id"], c["output"], f"{c['snr_db']:.1f}") for c in report.copies],
    )
    rows = []
    for label, scan in ((f"{report.leaked_owner}'s copy after {report.attack}", report.leak_scan),
                        ("unmarked model", report.unmarked_scan)):
        best = scan.get("best") or {}
        rows.append((label, scan.get("verdict"), best.get("owner_id"),
                     f"{best.get('bits_agree', '-')}/{best.get('bits_total', '-')}",
                     probability(best.get("false_alarm_probability"))))
    table("scans", ("file", "verdict", "best owner", "bits agree", "false alarm p"), rows)
    if report.ok:
        best = report.leak_scan["best"]
        console.print(
            f"[bold green]The leak names {report.named_owner}[/] (false-alarm probability "
            f"{probability(best['false_alarm_probability'])}); the unmarked model gives no match. "
            f"{report.seconds:.1f} s."
        )
    if report.report:
        console.print(
            f"Evidence report: {report.report['path']} (check it with `meshmark report verify "
            f"{report.report['path']} --public-key {report.report['public_key']}`)",
            soft_wrap=True,
        )
    else:
        console.print(f"[bold red]Demo failed:[/] named {report.named_owner!r}, "
                      f"expected {report.leaked_owner!r}.")


def register(app: typer.Typer) -> None:
    """Add the command to the root app."""
    app.command("demo")(demo)
