"""The Foxglove layout of config/foxglove_layout.json, built with foxglove-sdk's layout types.

The paper's panels (position and reference, tracking error, load force, d_hat, valve current) and the
loop's diagnostics. The tracking error is a Foxglove user script: e1 = x1 - x1d at each state's stamp,
x1d from the latest reference trajectory's point at or before it (as the controller samples it).
`python -m eha_control.tools.layout` writes the file; test_layout checks that it is this layout.
"""
from __future__ import annotations

import sys
from pathlib import Path

import foxglove.layouts as fl

LAYOUT_FILE = Path(__file__).resolve().parents[2] / "config" / "foxglove_layout.json"
ERROR_TOPIC = "/eha_script/tracking_error"

ERROR_SCRIPT = f"""// e1 = x1 - x1d [mm] at each /eha/state stamp; x1d from the latest /eha/reference trajectory
import {{ Input }} from "./types.ts";

type Output = {{ e1_mm: number }};

export const inputs = ["/eha/state", "/eha/reference"];
export const output = "{ERROR_TOPIC}";

let ref: any = undefined;
const sec = (t: any) => t.sec + t.nanosec * 1e-9;

export default function script(event: Input<"/eha/state"> | Input<"/eha/reference">): Output | undefined {{
  if (event.topic === "/eha/reference") {{
    ref = event.message;
    return undefined;
  }}
  if (ref === undefined || ref.points.length < 2) {{
    return undefined;
  }}
  const t = sec(event.message.header.stamp) - sec(ref.header.stamp);
  let i = 0;
  while (i < ref.points.length - 2 && sec(ref.points[i + 1].time_from_start) <= t) {{
    i++;
  }}
  const p = ref.points[i];
  const tau = t - sec(p.time_from_start);
  const x1d = p.positions[0] + p.velocities[0] * tau + 0.5 * p.accelerations[0] * tau * tau;
  return {{ e1_mm: 1e3 * (event.message.position[0] - x1d) }};
}}
"""


def plot(title: str, *series: tuple[str, str]) -> fl.PlotPanel:
    return fl.PlotPanel(title=title, config=fl.PlotConfig(paths=[fl.PlotSeries(value=v, label=label)
                                                                 for v, label in series]))


def foxglove_layout() -> fl.Layout:
    paper = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(content=plot("position x1 and reference x1d [m]",
                                  ("/eha/state.position[0]", "x1"),
                                  ("/eha/reference.points[0].positions[0]", "x1d"))),
        fl.SplitItem(content=plot("tracking error e1 [mm]", (f"{ERROR_TOPIC}.e1_mm", "e1"))),
        fl.SplitItem(content=plot("load force A x3 [N]", ("/eha/state.effort[0]", "A x3"))),
        fl.SplitItem(content=plot("disturbance estimate d_hat [N]",
                                  ("/eha/disturbance_estimate.wrench.force.x", "d_hat"))),
        fl.SplitItem(content=plot("valve current [mA]", ("/eha/valve_current.data", "commanded u"),
                                  ("/eha/applied_current.data", "applied"))),
    ])
    loop = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(content=fl.DiagnosticsSummaryPanel(title="nodes")),
        fl.SplitItem(proportion=2, content=fl.DiagnosticsDetailPanel(
            title="controller loop (rate, period p99, state age, theta_hat, gains)",
            config=fl.DiagnosticsDetailConfig(topic_to_render="/diagnostics", selected_hardware_id="eha",
                                              selected_name="eha/controller", numeric_precision=4))),
    ])
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=2, content=paper), fl.SplitItem(proportion=1, content=loop)]),
        user_scripts={"tracking_error": fl.UserScript(name="tracking error e1", source_code=ERROR_SCRIPT)})


def layout_json() -> str:
    return foxglove_layout().to_json() + "\n"


def main() -> int:
    LAYOUT_FILE.write_text(layout_json())
    print(f"wrote {LAYOUT_FILE}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
