"""The demo's goal lines (formatted figures per condition) and which goals were not met, which
decides ``robotstack demo``'s exit status."""

from __future__ import annotations

from typing import Any

from robotstack.runtime.demo.report import goal_lines, unmet_goals


def _report(completed: list[bool]) -> dict[str, Any]:
    return {
        "conditions": {"1": {}, "4": {}},
        "goals": {
            "selected_max_le_0.25_m": {"values": [0.0213, None], "met": False},
            "mismatched_map_over_1_m_in_changed_region": {
                "values": {"1": 2.18, "4": 1.5},
                "met": True,
            },
            "info_mismatched_map_lost_ratio_in_changed_region": {
                "values": {"1": 0.25, "4": None},
                "met": None,
            },
            "completed_all": {"values": completed, "met": all(completed)},
        },
    }


def test_goal_lines_print_each_conditions_figure_not_a_python_list() -> None:
    lines = goal_lines(_report([True, False]))
    assert lines == [
        "  goal selected_max_le_0.25_m: [red]NOT met[/red] (cond 1: 0.021 m, cond 4: -)",
        "  goal mismatched_map_over_1_m_in_changed_region: [green]met[/green] "
        "(cond 1: 2.180 m, cond 4: 1.500 m)",
        "  goal info_mismatched_map_lost_ratio_in_changed_region: [dim]info[/dim] "
        "(cond 1: 0.250, cond 4: -)",
        "  goal completed_all: [red]NOT met[/red] (cond 1: yes, cond 4: no)",
    ]


def test_unmet_goals_leave_out_info_lines_and_met_goals() -> None:
    assert unmet_goals(_report([True, False])) == ["selected_max_le_0.25_m", "completed_all"]
    report = _report([True, True])
    report["goals"]["selected_max_le_0.25_m"]["met"] = True
    assert unmet_goals(report) == []
