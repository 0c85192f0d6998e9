"""The Phoebus screen (service/share/phoebus/heron.bob), checked against Phoebus's own widget model.

Phoebus is a Java application that no package registry this project uses carries, so the screen is
not rendered here. It is checked instead against the widget schema of Phoebus's display builder as
its source defines it (ControlSystemStudio/phoebus, app/display/model/src/main/java/org/csstudio/
display/builder/model/): the properties each widget type defines (Widget.java, VisibleWidget.java,
PVWidget.java, BorderSupport.java and the widgets/*Widget.java of each type), the widget versions,
the structured properties (StripchartWidget's trace and y_axis, TableWidget's column, ComboWidget's
items, the rules of RulesWidgetProperty and the scripts of ScriptsWidgetProperty), enum ordinals
(EnumWidgetProperty stores an ordinal: FormatOption, HorizontalAlignment, VerticalAlignment,
RotationStep, PlotWidgetTraceType), colours and fonts. Its embedded scripts run here with the same
inputs Phoebus would give them (PVUtil's string and double arrays), and its rule expressions are
evaluated for every state the daemon serves.
"""

from __future__ import annotations

import builtins
import re
import xml.etree.ElementTree as ET
from types import SimpleNamespace

import pytest

from service import site_files
from service.daemon.runner import COMMANDS, STATES, Runner
from service.daemon.server import RunControl
from service.store import RunStore

SCREEN = site_files.PHOEBUS_SCREEN

WIDGET = {"name", "class", "x", "y", "width", "height", "actions", "rules", "scripts"}  # Widget.java
VISIBLE = WIDGET | {"visible", "tooltip"}  # VisibleWidget.java
PV = VISIBLE | {"pv_name", "border_alarm_sensitive"}  # PVWidget.java
BORDER = {"border_width", "border_color"}  # BorderSupport.java
PROPERTIES = {
    "label": VISIBLE | BORDER | {"text", "font", "foreground_color", "background_color", "transparent",
                                 "horizontal_alignment", "vertical_alignment", "rotation_step", "auto_size",
                                 "wrap_words"},
    "textupdate": PV | BORDER | {"font", "foreground_color", "background_color", "transparent", "format", "precision",
                                 "show_units", "horizontal_alignment", "vertical_alignment", "wrap_words",
                                 "rotation_step", "interactive"},
    "textentry": PV | BORDER | {"font", "foreground_color", "background_color", "format", "precision", "show_units",
                                "enabled", "wrap_words", "multi_line"},
    "combo": PV | {"font", "foreground_color", "background_color", "items", "items_from_pv", "editable", "enabled",
                   "confirm_dialog", "confirm_message", "password", "hash_password"},
    "checkbox": PV | {"bit", "label", "font", "foreground_color", "auto_size", "enabled", "confirm_dialog",
                      "confirm_message", "password"},
    "action_button": PV | {"text", "font", "foreground_color", "background_color", "transparent",
                           "horizontal_alignment", "vertical_alignment", "rotation_step", "enabled", "confirm_dialog",
                           "confirm_message", "password", "corner_radius"},
    "table": VISIBLE | {"border_alarm_sensitive", "font", "foreground_color", "background_color", "show_toolbar",
                        "columns", "pv_name", "editable", "row_selection_mode", "selection_pv"},
    "stripchart": VISIBLE | {"foreground_color", "background_color", "show_grid", "title", "title_font", "label_font",
                             "scale_font", "show_toolbar", "show_legend", "time_range", "y_axes", "traces"},
}
VERSIONS = {"textentry": "3.0.0", "action_button": "3.0.0"}  # the others: Widget.BASE_WIDGET_VERSION 2.0.0
DISPLAY = WIDGET | {"macros", "background_color", "grid_visible", "grid_color", "grid_step_x", "grid_step_y"}
STRUCTURES = {  # array property → (element tag, the element's properties)
    "traces": ("trace", {"name", "y_pv", "axis", "trace_type", "color", "line_width", "point_type", "point_size",
                         "visible"}),
    "y_axes": ("y_axis", {"title", "autoscale", "log_scale", "minimum", "maximum", "show_grid", "visible"}),
    "columns": ("column", {"name", "width", "editable", "options"}),
    "items": ("item", None),
}
ENUMS = {"format": 11, "horizontal_alignment": 3, "vertical_alignment": 3, "rotation_step": 4, "trace_type": 6}
BOOLEANS = {"visible", "border_alarm_sensitive", "transparent", "show_units", "wrap_words", "interactive", "auto_size",
            "enabled", "items_from_pv", "editable", "show_toolbar", "show_legend", "show_grid", "autoscale",
            "log_scale", "multi_line", "row_selection_mode", "grid_visible"}
INTEGERS = {"x", "y", "width", "height", "precision", "line_width", "axis", "bit", "corner_radius", "border_width",
            "point_size", "grid_step_x", "grid_step_y"}
COLORS = {"foreground_color", "background_color", "border_color", "color", "grid_color"}
FONTS = {"font", "title_font", "label_font", "scale_font"}
FONT_STYLES = {"REGULAR", "BOLD", "ITALIC", "BOLD_ITALIC"}  # WidgetFontStyle
FORMAT_STRING = 6  # FormatOption.STRING: "Force string, most important for array-of-bytes"
TRACE_STEP = 2  # PlotWidgetTraceType.STEP
PV_REF = re.compile(r"\$\(P\)([A-Z_]+)((?:\.[A-Z]+\$?)?)")


@pytest.fixture(scope="module")
def root() -> ET.Element:
    return ET.parse(SCREEN).getroot()


@pytest.fixture(scope="module")
def served(tmp_path_factory) -> set[str]:
    folder = tmp_path_factory.mktemp("screen")
    runner = Runner(RunStore(folder / "s.sqlite"), folder, lambda: None)
    return {name.removeprefix("HERON:") for name in RunControl(prefix="HERON:", runner=runner).pvdb}


def widgets(root: ET.Element) -> list[ET.Element]:
    return root.findall("widget")


def by_name(root: ET.Element, name: str) -> ET.Element:
    (found,) = [w for w in widgets(root) if w.findtext("name") == name]
    return found


def check_property(wtype: str, prop: ET.Element) -> None:
    tag, text = prop.tag, (prop.text or "").strip()
    where = f"{wtype}.{tag}"
    if tag in ENUMS:
        assert text.isdigit() and int(text) < ENUMS[tag], where
    elif tag in BOOLEANS:
        assert text in ("true", "false"), where
    elif tag in INTEGERS:
        assert re.fullmatch(r"-?\d+", text), where
    elif tag in COLORS:
        (color,) = list(prop)
        assert color.tag == "color" and set(color.attrib) <= {"name", "red", "green", "blue", "alpha"}, where
        assert all(0 <= int(color.get(c, "0")) <= 255 for c in ("red", "green", "blue")), where
    elif tag in FONTS:
        (font,) = list(prop)
        assert font.tag == "font" and font.get("style") in FONT_STYLES and float(font.get("size")) > 0, where
    elif tag in STRUCTURES:
        element, allowed = STRUCTURES[tag]
        assert prop and all(child.tag == element for child in prop), where
        for child in prop:
            if allowed is not None:
                assert {p.tag for p in child} <= allowed, (where, {p.tag for p in child} - allowed)
                for p in child:
                    check_property(f"{wtype}.{element}", p)
    elif tag == "actions":
        for action in prop:
            assert action.tag == "action" and action.get("type") == "write_pv", where
            assert {p.tag for p in action} <= {"pv_name", "value", "description"}, where
    elif tag == "rules":
        for rule in prop:
            assert rule.tag == "rule" and set(rule.attrib) == {"name", "prop_id", "out_exp"}, where
            assert rule.get("prop_id") in PROPERTIES[wtype] and rule.get("out_exp") == "false", where
            for part in rule:
                assert part.tag in ("exp", "pv_name"), where
                if part.tag == "exp":
                    (value,) = list(part)
                    assert set(part.attrib) == {"bool_exp"} and value.tag == "value", where
                    for p in value:  # the value is the rule's property, in that property's own form
                        check_property(wtype, ET.fromstring(f"<{rule.get('prop_id')}>{ET.tostring(p, 'unicode')}"
                                                            f"</{rule.get('prop_id')}>"))
    elif tag == "scripts":
        for script in prop:
            assert script.tag == "script" and script.get("file") == "EmbeddedPy", where
            assert [p.tag for p in script][0] == "text" and {p.tag for p in script} == {"text", "pv_name"}, where


def test_every_widget_and_property_is_one_phoebus_defines(root):
    assert root.tag == "display" and root.get("version") == "2.0.0"
    assert {p.tag for p in root} - {"widget"} <= DISPLAY
    assert root.find("macros/P").text == "HERON:"
    for w in widgets(root):
        wtype = w.get("type")
        assert wtype in PROPERTIES, wtype
        assert w.get("version") == VERSIONS.get(wtype, "2.0.0"), (wtype, w.findtext("name"))
        names = {p.tag for p in w}
        assert names <= PROPERTIES[wtype], (wtype, w.findtext("name"), names - PROPERTIES[wtype])
        assert {"name", "x", "y", "width", "height"} <= names
        for prop in w:
            check_property(wtype, prop)


def test_widgets_lie_inside_the_display_without_overlapping(root):
    width, height = int(root.findtext("width")), int(root.findtext("height"))
    boxes = []
    for w in widgets(root):
        x, y, dx, dy = (int(w.findtext(k)) for k in ("x", "y", "width", "height"))
        assert 0 <= x and x + dx <= width and 0 <= y and y + dy <= height, w.findtext("name")
        boxes.append((w.findtext("name"), x, y, x + dx, y + dy))
    for i, (a, ax0, ay0, ax1, ay1) in enumerate(boxes):
        for b, bx0, by0, bx1, by1 in boxes[i + 1:]:
            assert ax1 <= bx0 or bx1 <= ax0 or ay1 <= by0 or by1 <= ay0, (a, b)


def test_the_screen_uses_only_served_pvs_and_offers_every_command(root, served):
    used = {m.group(1): m.group(2) for e in root.iter() for m in PV_REF.finditer(e.text or "")}
    assert set(used) <= served, set(used) - served
    assert {field for field in used.values() if field} == {".VAL$"}  # MSG in full: a long-string read
    assert {"STATE", "MSG", "CMD", "CONFIG", "CONFIGS", "SEED_RUN", "TARGET_RUN", "DRY_RUN", "EVAL", "N_EVAL",
            "OBJ", "OBJ_BEST", "PRIOR_W", "PRIOR_R", "VAR_LOW", "VAR_HIGH", "HEARTBEAT"} <= set(used)
    writes = [(a.findtext("pv_name"), a.findtext("value")) for a in root.iter("action")]
    assert writes == [("$(P)CMD", c) for c in COMMANDS if c != "NONE"]
    msg = by_name(root, "MSG.VAL$")
    assert msg.findtext("pv_name") == "$(P)MSG.VAL$" and int(msg.findtext("format")) == FORMAT_STRING


class FakePV:
    """What an embedded script's `pvs[i]` is, holding one value."""

    def __init__(self, value):
        self.value = value


class FakeWidget:
    def setItems(self, items):  # ComboWidget.setItems
        self.items = list(items)

    def setValue(self, rows):  # TableWidget.setValue
        self.rows = [list(r) for r in rows]


def run_script(widget: ET.Element, values: dict[str, object]) -> FakeWidget:
    """Run the widget's embedded script as Phoebus would: `pvs` in the script's order, PVUtil reading them."""
    (script,) = widget.iter("script")
    pvs = [FakePV(values[PV_REF.match(p.text).group(1)]) for p in script.iter("pv_name")]
    pvutil = SimpleNamespace(getStringArray=lambda pv: [str(v) for v in pv.value],
                             getDoubleArray=lambda pv: [float(v) for v in pv.value])

    def _import(name, *args, **kw):
        assert name == "org.csstudio.display.builder.runtime.script", name  # PVUtil's package in Phoebus
        return SimpleNamespace(PVUtil=pvutil)

    target = FakeWidget()
    code = compile(script.findtext("text"), f"{widget.findtext('name')} script", "exec")
    exec(code, {"__builtins__": {**vars(builtins), "__import__": _import}, "pvs": pvs, "widget": target})
    return target


def test_the_config_picker_offers_the_configs_the_daemon_lists(root):
    combo = by_name(root, "CONFIG")
    assert combo.get("type") == "combo" and combo.findtext("pv_name") == "$(P)CONFIG"
    assert combo.findtext("items_from_pv") == "false"  # CONFIG is a string PV: its items come from CONFIGS
    assert run_script(combo, {"CONFIGS": ["amis", "injector_13d", "injector_9d"]}).items == [
        "amis", "injector_13d", "injector_9d"]
    assert run_script(combo, {"CONFIGS": [""]}).items == []  # the daemon's empty list


def test_the_variables_table_shows_name_unit_value_best_start_low_and_high(root):
    table = by_name(root, "variables")
    headers = [c.findtext("name") for c in table.iter("column")]
    assert headers == ["Name", "Unit", "Now", "Best", "At start", "Low", "High"]
    values = {"VAR_NAMES": ["QUAD:IN20:361:BCTRL", "SOLN:IN20:121:BCTRL"], "VAR_UNITS": ["kG", "kG*m"],
              "VAR_VALUES": [-3.1, 0.4772], "VAR_BEST": [-3.25, 0.48], "VAR_INITIAL": [-2.5, 0.47],
              "VAR_LOW": [-4.0, 0.37], "VAR_HIGH": [-2.0, 0.52]}
    assert run_script(table, values).rows == [
        ["QUAD:IN20:361:BCTRL", "kG", "-3.1", "-3.25", "-2.5", "-4", "-2"],
        ["SOLN:IN20:121:BCTRL", "kG*m", "0.4772", "0.48", "0.47", "0.37", "0.52"],
    ]
    idle = {k: [] for k in values} | {"VAR_NAMES": [""], "VAR_UNITS": [""]}  # no run yet
    assert run_script(table, idle).rows == []


def test_the_constraints_table_shows_value_limit_violations_and_prior_weight(root):
    table = by_name(root, "constraints")
    assert [c.findtext("name") for c in table.iter("column")] == ["Name", "Now", "Limit", "Violations", "Prior weight"]
    values = {"CON_NAMES": ["emit_x", "loss"], "CON_VALUES": [0.52, float("nan")], "CON_LIMITS": [0.6, 0.1],
              "CON_VIOLATIONS": [2.0, 0.0], "CON_PRIOR_W": [0.873, float("nan")]}
    assert run_script(table, values).rows == [["emit_x", "0.52", "0.6", "2", "0.87"], ["loss", "", "0.1", "0", ""]]
    assert run_script(table, {k: [] for k in values} | {"CON_NAMES": [""]}).rows == []  # no constraints
    assert by_name(root, "VIOLATIONS").findtext("pv_name") == "$(P)VIOLATIONS"


def test_the_state_shows_in_one_colour_per_state_fault_in_red(root):
    state = by_name(root, "STATE")
    (rule,) = state.iter("rule")
    assert rule.get("prop_id") == "background_color" and rule.findtext("pv_name") == "$(P)STATE"
    colours = {}
    for s in STATES:  # each rule expression evaluated as Phoebus's rule script does, with pvStr0 the state
        hits = [e for e in rule.iter("exp") if eval(e.get("bool_exp"), {}, {"pvStr0": s})]
        assert len(hits) == 1, s
        c = hits[0].find("value/color")
        colours[s] = tuple(int(c.get(k)) for k in ("red", "green", "blue"))
    assert len(set(colours.values())) == len(STATES)
    red, green, blue = colours["FAULT"]
    assert red > 200 and green < 100 and blue < 100


def test_strip_charts_plot_objective_best_w_and_r_as_steps(root):
    charts = {w.findtext("name"): w for w in widgets(root) if w.get("type") == "stripchart"}
    traces = {name: [(t.findtext("y_pv"), int(t.findtext("trace_type"))) for t in w.iter("trace")]
              for name, w in charts.items()}
    assert traces == {
        "objective history": [("$(P)OBJ", TRACE_STEP), ("$(P)OBJ_BEST", TRACE_STEP)],
        "prior history": [("$(P)PRIOR_W", TRACE_STEP), ("$(P)PRIOR_R", TRACE_STEP)],
    }
    (axis,) = charts["prior history"].iter("y_axis")
    assert (float(axis.findtext("minimum")), float(axis.findtext("maximum"))) == (-1.0, 1.0)  # r and w both fit
