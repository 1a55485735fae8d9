"""Review from the command line: recordings opened in the Rerun viewer with the review layout."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from flows import view
from pilotcore.errors import PilotcoreError

app = typer.Typer()


def _recording_files(recordings: list[Path]) -> list[Path]:
    """The .rrd files given and those under the folders given, each once."""
    files: list[Path] = []
    for path in recordings:
        if path.is_dir():
            files += sorted(path.rglob("*.rrd"))
        elif path.suffix == ".rrd" and path.is_file():
            files.append(path)
        else:
            raise PilotcoreError(f"{path}: not a .rrd file or a folder (run the stage that records it first)")
    if not files:
        raise PilotcoreError(f"{', '.join(map(str, recordings))}: no .rrd files found")
    return list(dict.fromkeys(p.resolve() for p in files))  # a folder and a file in it: the file once


@app.command("view")
def view_command(
    recordings: Annotated[list[Path], typer.Argument(help="Rerun files (.rrd) or folders of them.")],
    rollout: Annotated[list[str] | None, typer.Option(
        "--rollout", help="Only this rollout (a name such as chandelle-vt750-h15000, or a glob); two or more "
        "picked, from one file or several, are compared side by side.")] = None,
    web: Annotated[bool, typer.Option("--web", help="The bundled web viewer on 127.0.0.1.")] = False,
    port: Annotated[int, typer.Option("--port", help="Web viewer port (its data server on the next one).")] = 9090,
    screenshot: Annotated[Path | None, typer.Option(
        "--screenshot", help="Take a PNG of the web viewer in headless Chromium and exit.")] = None,
    blueprint_out: Annotated[Path | None, typer.Option(
        "--blueprint-out", help="Only write the layout (.rbl) here; do not open a viewer.")] = None,
) -> None:
    """Open recordings in the Rerun viewer with the review layout (3D paths, P/Q/R vs reference, controls,
    lambda, training curves; a tab per rollout)."""
    files = _recording_files(recordings)
    folder = view.cache_folder()
    plan = view.plan(files, rollout or [], folder, screenshot=screenshot is not None, layout_out=blueprint_out)
    if blueprint_out is not None:
        typer.echo(f"wrote {', '.join(map(str, plan.layouts))} for {', '.join(map(str, plan.recordings))}")
        return
    if screenshot is not None:  # on free ports, whatever --port says: another viewer may hold that one
        shot = view.screenshot(plan, screenshot, view.free_port_pair(), folder)
        typer.echo(f"wrote {screenshot} ({shot.plotted} plotted and {shot.path} path pixels)")
        return
    if web:
        typer.echo(f"web viewer: {view.web_url(port)}")
    raise typer.Exit(code=view.open_viewer(plan, web, port, folder))
