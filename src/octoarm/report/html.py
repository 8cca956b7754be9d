"""The reproduction report: one self-contained HTML page (figures embedded as base64 PNG).

For each of the paper's Figures 1-6 and 11-13 the page shows octoarm's
figure beside a caption saying what the paper's shows; then one table with
every number the paper reports against ours (the :class:`Comparison` rows of
every study, with the difference and its explanation), the probe interval
the reproduction uses and why, and every model choice that fills a gap in
the papers (MODEL.md section 12) with the value used.
"""

from __future__ import annotations

import base64
import datetime
import html
from collections.abc import Mapping
from pathlib import Path

from octoarm import __version__
from octoarm.experiments.common import StudyOutput
from octoarm.io.atomic import write_text_atomic

#: The paper's figures: (number, study, figure key in the study's outputs, the paper's caption).
PAPER_FIGURES: tuple[tuple[str, str, str, str], ...] = (
    ("1", "reaching", "fig1", ("Applying an external force 0.095 m from the base at t = 0.125 s of a "
     "reach; the stiffness is measured at the white circle, halfway between a dorsal and a ventral "
     "muscle; the force is applied in 16 directions. Red segments: high activation; green: low.")),
    ("2", "reaching", "fig2", ("Stiffness ellipses on the arm during reaching, scaled to about the same "
     "size with shape and angle kept; generally aligned with the arm's tangent, with some deviation "
     "at the bend point (blue arrow).")),
    ("3", "reaching", "fig3", ("Size, shape and delta orientation of the stiffness ellipse through the "
     "reach, one curve per segment: proximal segments stiffen first.")),
    ("4", "bending", "fig4", "Two bent arm configurations with stiffness ellipses (scaled to fit)."),
    ("5", "bending", "fig5", ("Major and minor axes of the ellipse against bend angle; error bars: "
     "variation along the arm. Tangential stiffness falls and perpendicular rises with the bend.")),
    ("6", "bending", "fig6", ("Size, shape and delta orientation against bend angle; error bars: "
     "variation along the arm. Area -25 % from 0 to 63 deg, rounder, orientation error < 4 deg.")),
    ("11", "theory", "fig11", ("Analytical stiffness prediction compared with the stiffness evaluated "
     "from simulation along the arm at the end of reaching.")),
    ("12", "theory", "fig12", ("Error in predicting the simulated stiffness with the four analytical "
     "models (zero / non-zero rest length, at equilibrium / actual configuration).")),
    ("13", "robustness", "fig13", ("Error in tangential stiffness per segment with F_ext = 0.1 N "
     "against the 0.01 N baseline: under 1 % for segments 1-15, up to 41 % for the last 5.")),
)

STYLE = """
body{font-family:system-ui,sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222}
h1{font-size:1.6em} h2{margin-top:2em;border-bottom:1px solid #ccc}
figure{margin:1.5em 0;display:flex;gap:1.5em;align-items:flex-start}
figure img{max-width:70%;border:1px solid #ddd}
figcaption{font-size:.92em;max-width:30%}
table{border-collapse:collapse;width:100%;font-size:.88em}
th,td{border:1px solid #ccc;padding:4px 6px;vertical-align:top;text-align:left}
th{background:#f3f3f3} .yes{color:#1b7f1b;font-weight:bold} .no{color:#b00020;font-weight:bold}
.undecided{color:#a06000;font-weight:bold}
.note{background:#f8f8f0;padding:.6em 1em;border-left:4px solid #cc9}
"""


def _img(path: Path) -> str:
    data = base64.b64encode(Path(path).read_bytes()).decode("ascii")
    return f'<img alt="{html.escape(Path(path).name)}" src="data:image/png;base64,{data}">'


def _agree(value) -> str:
    if value is None:
        return "<td>-</td>"
    return '<td class="yes">yes</td>' if value else '<td class="no">no</td>'


def _verdict(row) -> str:
    """The "agrees" cell of a row: yes, no, "-" (no claim) or, for an ensemble, undecided."""
    if getattr(row, "undecided", False):
        return '<td class="undecided">undecided</td>'
    return _agree(row.agrees)


def _parameters_clause(ensemble: Mapping) -> str:
    """", and its physical constants by LEVEL (relative)" when the ensemble perturbed them."""
    level = ensemble.get("parameters_relative", 0.0)
    return f", and its physical constants by {level:g} (relative)" if level else ""


def _ensemble_note(outputs: Mapping[str, StudyOutput]) -> str:
    """A paragraph on the ensemble the rows come from ("" for single runs)."""
    runs = {name: o.summary["ensemble"] for name, o in outputs.items()
            if isinstance(o.summary, Mapping) and "ensemble" in o.summary}
    if not runs:
        return ""
    first = next(iter(runs.values()))
    text = (f"Every row of {', '.join(runs)} is an ensemble of {first['members']} members whose "
            f"initial nodes are perturbed by {first['perturbation_relative']:g} of the arm's "
            f"length{_parameters_clause(first)} (seeds {first['seed']} to "
            f"{first['seed'] + first['members'] - 1}): the value "
            "is the median over the members, with the 5th to 95th percentile; a row agrees or "
            "disagrees only where every member does, otherwise it is undecided. The figures are "
            "member 0's.")
    return f"<p class='note'><b>Ensemble.</b> {html.escape(text)}</p>"


def _config_of(outputs: Mapping[str, StudyOutput], study: str, packaged: str):
    """The resolved configuration a study ran with, or (not run) its packaged one."""
    from octoarm.io.config import packaged_config, parse_config

    out = outputs.get(study)
    if out is not None and out.config is not None:
        return out.config
    return parse_config(packaged_config(packaged))


def model_choices(outputs: Mapping[str, StudyOutput]) -> list[tuple[str, str, str]]:
    """Every gap-filling choice (MODEL.md 12 and octoarm's own) with the value the run used:
    (item, gap, value), read from the studies' resolved configurations."""
    from octoarm.io.config import build_params

    cfg = _config_of(outputs, "reaching", "reaching")
    bend_cfg = _config_of(outputs, "bending", "bending")
    params = build_params(cfg)
    law = params.muscle_law
    probe = cfg.probe
    bend = bend_cfg.study.bending
    wave = cfg.activation.model_dump()
    posture = cfg.initial.model_dump()
    bend_arm = bend_cfg.arm
    curves = getattr(law, "curves", None)  # a non-default family or a table says which
    rows = [
        ("12.1 force-length curves f_a, f_p", "data-driven curves in paper I, not readable",
         f"{type(curves).__name__}: {curves.name}"
         if curves is not None and curves.name != "placeholder" else
         f"{type(getattr(law, 'curves', law)).__name__} (MODEL.md 4.5 placeholder)"),
        ("12.2 drag", "reference areas, velocity, node split",
         (f"{params.drag_area.value} area, {params.drag_velocity.value} velocity, 1/4 split; "
         f"C_tan {float(params.c_tan)}, C_per {float(params.c_per)}")),
        ("12.3 transverse muscles", "one per boundary or two per segment",
         "one per boundary, tributary area l w"),
        ("12.4 reaching activation", "groups, amplitude, sigmoid width, sustain",
         (f"all groups, a_max {wave['a_max']}, tau {wave['tau_s']} s, travel time "
         f"{wave['travel_time_s']} s, sustained") if wave["kind"] == "wave"
         else f"{wave['kind']} activation"),
        ("12.5 initial bent posture", "not readable",
         (f"straight {posture['straight_length_m']} m, arc radius {posture['radius_m']} m through "
         f"{posture['bend_angle_deg']} deg, projected onto the constraint")
         if posture["posture"] == "bent" else "the straight rest arm"),
        ("12.6 drift control and integrator", "not stated",
         (f"Baumgarte zeta {float(params.baumgarte_zeta)}, omega {float(params.baumgarte_omega)} rad/s; "
         f"Rodas4 with exact Jacobian, rtol {cfg.simulation.rtol:g}, step ceiling "
         f"{cfg.simulation.max_step_s:g} s")),
        ("12.7 base", "not stated", {"clamped": "clamped (both base nodes)",
                                     "pinned": "pinned (the base bar turns about its midpoint)",
                                     "free": "free"}[params.base_condition.value]),
        ("12.8 pressure units and C", "", "C = G^T, p in N/m, P = p / d_k in Pa"),
        ("12.9 depth of a tapered segment", "", "d_k = V_k / A_k0 (frustum volumes)"),
        ("12.10 taper law", "only the end widths", "linear"),
        ("12.11 muscle damping", "only f_v known", f"passive damping c_visc {float(getattr(law, 'c_visc', 0.0))}"),
        ("12.12 f_v sign and kinks", "", f"v* > 0 lengthening; kinks smoothed over {float(getattr(law, 'fv_smoothing', 0.0))}"),
        ("12.13 rest/optimal ratio", "per group not stated", "0.8 for every muscle"),
        ("12.14 segment count", "", f"N = {params.n_segments}"),
        ("12.15 bend point", "", ("adjacent orientations differing by more than 45 deg; region nearest "
         "the activation front")),
        ("12.16 bending-arm size", "not given",
         f"{bend_arm.shape.value} segments, N = {bend_arm.n_segments}, L = {bend_arm.length_m} m"
         + (f", w = l = L/N = {bend_arm.length_m / bend_arm.n_segments * 1e3:.3g} mm"
            if bend_arm.shape.value == "square" else "")),
        ("12.17 orientation of the plane", "not known", (f"vertical plane, gravity {float(params.gravity)} "
         "m/s^2 along -y, base segment along +x")),
        ("12.18 masses of the bending arm", "", "V_k = w^2 l, 1/4 per corner"),
        ("octoarm: static force of a probe", "what 'pressure with velocity terms zero' includes",
         (f"{params.static_pressure_load.value} (the probe force enters the static pressure; the "
         "configuration-only alternative is stored as *_alt)")),
        ("octoarm: probe interval", "not stated by the paper",
         f"{probe.interval_s * 1e3:g} ms in {probe.steps} fixed Rodas4 steps, F_ext "
         f"{probe.force_n:g} N in {probe.n_directions} directions (see the probe-interval study)"),
        ("octoarm: probe force split", "'applied to both nodes'",
         "F_ext on each of the two nodes" if probe.force_split.value == "each"
         else "F_ext / 2 on each of the two nodes"),
        ("octoarm: bending activation level", "only the ratio a_D / a_V given",
         (f"{bend.level.value}: mean longitudinal activation {bend.longitudinal_reference}, "
         f"transverse {bend.transverse}")),
        ("octoarm: bending steady state", "criterion not stated",
         ("static equilibrium by Newton continuation, checked by simulation (speeds < 1e-6 m/s) and "
         "linear stability")),
    ]
    return rows


def _interval_note(outputs: Mapping[str, StudyOutput]) -> str:
    pi = outputs.get("probe_interval")
    probe = _config_of(outputs, "reaching", "reaching").probe
    text = (f"The paper does not state its probe interval. This run uses dt_probe = "
            f"{probe.interval_s * 1e3:g} ms ([probe] interval_s): short against the 1 s motion, "
            f"long against the {probe.steps} fixed Rodas4 steps that resolve it.")
    if pi is None:
        text += (" The probe-interval study, which measures how the estimate depends on it, was not "
                 "run here (it runs in the full reproduction, or with --studies all).")
    else:
        for c in pi.comparisons:
            if "interval" in c.quantity.lower():
                text += f" {c.quantity}: {c.octoarm}. {c.explanation}"
                break
    return html.escape(text)


def _impedance_section(outputs: Mapping[str, StudyOutput]) -> list[str]:
    """Beyond the paper (issue 17): the point impedance of the reach, from the reaching
    summary's ``impedance`` entry; nothing where the reaching study did not run or predates it."""
    out = outputs.get("reaching")
    imp = None if out is None else out.summary.get("impedance")
    if not imp:
        return []
    rows = (("rotational stiffness K_theta", "N m/rad", "K_theta_N_m_per_rad"),
            ("rotational damping B_theta", "N m s/rad", "B_theta_N_m_s_per_rad"),
            ("rotational inertia", "kg m^2/rad^2", "inertia_theta_kg_m2_per_rad2"),
            ("relaxed / probe major eigenvalue", "1", "relaxed_over_probe_major_eigenvalue"))
    parts = ["<h2 id='impedance'>Point impedance (beyond the paper)</h2>",
             f"<p>{html.escape(imp['definition'])}, {imp['n_points']} points; the largest static "
             f"residual force of the states is {imp['max_equilibrium_residual_n']:.3g} N (the "
             "relaxed limit is quasi-static: on the moving arm it differs from the 2 ms probe). "
             "See docs/impedance.md.</p>",
             "<table id='impedance-table'><tr><th>quantity</th><th>units</th><th>median</th>"
             "<th>min</th><th>max</th></tr>"]

    def cell(v):
        return "-" if v is None else f"{v:.4g}"

    for label, units, key in rows:
        v = imp[key]
        parts.append(f"<tr><td>{html.escape(label)}</td><td>{html.escape(units)}</td>"
                     f"<td>{cell(v['median'])}</td><td>{cell(v['min'])}</td>"
                     f"<td>{cell(v['max'])}</td></tr>")
    parts.append("</table>")
    return parts


def _identify_cell(study: str, row, identify: Mapping | None) -> str:
    """The comparisons table's cell at the identification study's chosen setting ("" without
    the study's column; "-" for a row the study does not evaluate)."""
    if identify is None:
        return ""
    from octoarm.experiments.verdicts import ROWS, is_row

    spec = next((r for r in ROWS if is_row(r, study, row)), None)
    got = identify["consistency"]["at_selected"].get(spec.id) if spec is not None else None
    return "<td>-</td>" if got is None else _row_cell(got)


def _row_cell(got: Mapping) -> str:
    """A verdict row at one setting of the identification study: its text and yes / no / -."""
    agrees = got.get("agrees")
    mark = {True: "yes", False: "no"}.get(agrees, "-")
    cls = {True: " class='yes'", False: " class='no'"}.get(agrees, "")
    return f"<td{cls}>{html.escape(str(got.get('text', '-')))} ({mark})</td>"


def _identify_section(identify: Mapping | None, figure: Path | None) -> list[str]:
    """The identification study's own section (issue 16): the setting chosen on the declared
    rows, the held-out rows there, and whether one setting makes every row agree."""
    if identify is None:
        return []
    from octoarm.experiments.identify import ROWS

    c = identify["consistency"]
    pairs = c["contradicting_pairs"]
    parts = [
        "<h2 id='identify'>Which unstated choices reproduce the paper (identification study)</h2>",
        f"<p>The paper's {len(identify['rows'])} verdict rows at {len(identify['points'])} "
        "settings of the choices it leaves open (the probe interval, the static-force definition, "
        "the force split, the force-length curve, the tip width, ...; each setting on runs of its "
        "own, <code>octoarm identify</code>, docs/identify.md). The setting was chosen on the rows "
        f"{html.escape(', '.join(identify['selection_rows']))} only (declared before any ran; the "
        "most agreeing, ties to the one nearest the paper's claims on them): <b>"
        f"{html.escape(c['selected'])}</b>, where {c['selection_agree']} of "
        f"{c['selection_total']} of them agree (spec default {c['default_selection_agree']}). "
        f"Of the other rows, not looked at in choosing, {c['held_out_agree']} of "
        f"{c['held_out_total']} agree there (spec default {c['default_held_out_agree']}).</p>",
        "<p>" + (f"Every row agrees at: {html.escape(', '.join(c['every_row_holds_at']))}."
                 if c["every_row_holds_at"] else
                 f"No setting of the grid makes every row agree; at most {c['most_rows_agree']} "
                 f"do ({html.escape(c['most_rows_at'])}). Rows that agree at no setting: "
                 f"{html.escape(', '.join(c['never_agree']) or 'none')}. Pairs of rows that each "
                 f"agree somewhere but never together: {len(pairs)}"
                 + (": " + html.escape("; ".join(" / ".join(p["rows"]) for p in pairs[:12]))
                    if pairs else "") + ".")
        + (f" Failed settings: {html.escape(', '.join(identify['failed_points']))}."
           if identify.get("failed_points") else "") + "</p>",
    ]
    if figure is not None and Path(figure).is_file():
        parts.append(f"<figure id='identify-figure'>{_img(Path(figure))}<figcaption><b>The verdict "
                     "rows at every setting</b> (identification study).</figcaption></figure>")
    parts.append("<table id='identify-table'><tr><th>row</th><th>figure</th><th>spec default</th>"
                 f"<th>chosen: {html.escape(c['selected'])}</th></tr>")
    for r in ROWS:
        cells = [_row_cell(c[key].get(r.id, {})) for key in ("at_default", "at_selected")]
        star = " *" if r.id in identify["selection_rows"] else ""
        parts.append(f"<tr class='identify-row'><td>{html.escape(r.id)}{star}</td>"
                     f"<td>{html.escape(r.figure)}</td>{''.join(cells)}</tr>")
    parts.append("</table><p>*: a row the setting was chosen on.</p>")
    return parts


def write_report(path, outputs: Mapping[str, StudyOutput], *, quick: bool = False,
                 wall_s: Mapping[str, float] | None = None, identify: Mapping | None = None,
                 identify_figure: Path | None = None) -> Path:
    """Write the self-contained report page to ``path`` (atomically) and return the path.

    ``identify``: the identification study's summary (``identify_summary.json``), which adds
    its section and a column of the comparisons table at its chosen setting;
    ``identify_figure``: its figure.
    """
    path = Path(path)
    wall_s = wall_s or {}
    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        "<title>octoarm: reproduction of Held, Yekutieli &amp; Flash (ICRA 2012)</title>",
        f"<style>{STYLE}</style></head><body>",
        ("<h1>octoarm reproduction of Held, Yekutieli &amp; Flash, “Characterizing the Stiffness of "
        "a Multi-Segment Flexible Arm During Motion” (ICRA 2012)</h1>"),
        f"<p>octoarm {html.escape(__version__)}, {'quick' if quick else 'full'} run, written "
        f"{datetime.datetime.now(datetime.UTC).strftime('%Y-%m-%d %H:%M UTC')}. Studies: "
        + ", ".join(f"{html.escape(n)} ({'reused' if o.reused else 'computed'}"
                    f"{f', {wall_s[n]:.0f} s' if n in wall_s else ''})" for n, o in outputs.items())
        + ".</p>",
        f"<p class='note'><b>Probe interval.</b> {_interval_note(outputs)}</p>",
        *filter(None, [_ensemble_note(outputs)]),
        "<h2>Figures</h2>",
    ]
    for number, study, key, caption in PAPER_FIGURES:
        out = outputs.get(study)
        if out is None or key not in out.figures:
            parts.append(f"<p id='fig{number}'><b>Figure {number}</b>: not run ({html.escape(study)}).</p>")
            continue
        parts.append(
            f"<figure id='fig{number}'>{_img(out.figures[key])}<figcaption><b>Figure {number} "
            f"(octoarm, {html.escape(study)} study).</b><br>The paper's Figure {number} shows: "
            f"{html.escape(caption)}</figcaption></figure>"
        )
    for study, out in outputs.items():
        extra = [k for k in out.figures if k not in {f[2] for f in PAPER_FIGURES if f[1] == study}]
        for key in extra:
            p = Path(out.figures[key])
            if p.suffix.lower() == ".png":
                parts.append(f"<figure id='{html.escape(study)}-{html.escape(key)}'>{_img(p)}<figcaption>"
                             f"<b>{html.escape(study)}: {html.escape(p.name)}</b> (beyond the paper)"
                             "</figcaption></figure>")
    parts.append("<h2>The paper's numbers against octoarm's</h2>")
    column = ("" if identify is None else "<th>at the identification study's chosen setting "
              f"({html.escape(identify['consistency']['selected'])})</th>")
    parts.append("<table id='comparisons'><tr><th>figure</th><th>quantity</th><th>paper</th>"
                 f"<th>octoarm</th><th>agrees</th>{column}<th>difference and explanation</th></tr>")
    for study, out in outputs.items():
        for c in out.comparisons:
            parts.append(
                f"<tr class='row'><td>{html.escape(c.figure)}</td><td>{html.escape(c.quantity)}</td>"
                f"<td>{html.escape(c.paper)}</td><td>{html.escape(c.octoarm)}</td>{_verdict(c)}"
                f"{_identify_cell(study, c, identify)}<td>{html.escape(c.explanation)}</td></tr>"
            )
    parts.append("</table>")
    parts.extend(_identify_section(identify, identify_figure))
    parts.extend(_impedance_section(outputs))
    parts.append("<h2>Model choices that fill gaps in the papers</h2>")
    parts.append("<table id='choices'><tr><th>item (MODEL.md 12)</th><th>what the papers leave open</th>"
                 "<th>value used</th></tr>")
    for item, gap, value in model_choices(outputs):
        parts.append(f"<tr><td>{html.escape(item)}</td><td>{html.escape(gap)}</td>"
                     f"<td>{html.escape(value)}</td></tr>")
    # a browser opening the page records how many figures decoded (read by scripts/check_report.py)
    parts.append("</table><script>window.addEventListener('load',function(){var im=document.images,"
                 "ok=0;for(var i=0;i<im.length;i++){if(im[i].complete&&im[i].naturalWidth>0)ok++;}"
                 "document.body.setAttribute('data-images-loaded',ok+'/'+im.length);});</script>"
                 "</body></html>")
    return write_text_atomic(path, "\n".join(parts))
