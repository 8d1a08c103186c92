"""What the add-on's panels share: the sidebar tab, sub-panels under the main panel, setting rows."""
from __future__ import annotations

from . import jobs


def clock(seconds: float | None) -> str:
    if seconds is None:
        return "--:--"
    seconds = int(round(seconds))
    return f"{seconds // 60}:{seconds % 60:02d}"


STATUS_ICONS = {"INFO": "INFO", "WARNING": "ERROR", "ERROR": "CANCEL"}


class SidebarPanel:
    """A panel in the 3D Viewport's sidebar tab "AIM2PC"."""

    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "AIM2PC"


class SubPanel(SidebarPanel):
    """A closed sub-panel of the AIM2PC panel."""

    bl_parent_id = "AIM2PC_PT_reconstruct"
    bl_options = {"DEFAULT_CLOSED"}


def draw_props(layout, settings, *names: str) -> None:
    """The settings ``names``, one under the other."""
    for name in names:
        layout.prop(settings, name)


def idle_column(layout):
    """A column that is greyed out while a job runs (its buttons would start another)."""
    column = layout.column()
    column.enabled = not jobs.busy()
    return column


def wrap(text: str, width: int) -> list[str]:
    lines, line = [], ""
    for word in text.split():
        if line and len(line) + 1 + len(word) > width:
            lines.append(line)
            line = word
        else:
            line = f"{line} {word}" if line else word
    return lines + ([line] if line else [])


def draw_wrapped(layout, text: str, width: int, icon: str, alert: bool = False) -> None:
    """``text`` as labels of at most ``width`` characters, ``icon`` on the first."""
    column = layout.column(align=True)
    column.alert = alert
    for index, line in enumerate(wrap(text, width)):
        column.label(text=line, icon=icon if index == 0 else "BLANK1")
