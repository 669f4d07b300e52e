"""The parts of the synthesis report that explain its speed: CPU time per step, yields per
object family, and the screen's audit (see :class:`data_prep.synth.engine.SynthOptions`).

CPU seconds, not the wall clock, are the measure here: they count only this run's work, so a
machine shared with other jobs gives the same figures as an idle one. ``validated_per_s_2_cores``
is what two fully busy workers would reach, ``2 × validated / CPU seconds``.
"""

from __future__ import annotations

from data_prep.synth.engine import AttemptStats


def _rate(st: AttemptStats) -> float:
    return st.success / max(st.attempts, 1)


def step_report(total: AttemptStats, per_family: dict[str, AttemptStats]) -> dict:
    steps = {
        "place": total.place_cpu_s,
        "close": total.close_cpu_s,
        "screen": total.screen_cpu_s,
        "simulate_pass": total.sim_pass_cpu_s,
        "simulate_fail": total.sim_fail_cpu_s,
    }
    steps["other"] = max(total.cpu_s - sum(steps.values()), 0.0)
    out: dict = {
        "process_cpu_s": total.cpu_s,
        "validated_per_process_cpu_s": total.success / total.cpu_s if total.cpu_s else None,
        "validated_per_s_2_cores": 2 * total.success / total.cpu_s if total.cpu_s else None,
        "step_cpu_s": steps,
        "screened_attempts": total.screened,
        "per_family": {
            name: {"attempts": st.attempts, "success": st.success, "yield": _rate(st)}
            for name, st in sorted(per_family.items())
        },
    }
    audited = (
        total.audit_pass_kept + total.audit_pass_rejected + total.audit_fail_kept
        + total.audit_fail_rejected
    )  # fmt: skip
    if audited:
        passing = total.audit_pass_kept + total.audit_pass_rejected
        failing = total.audit_fail_kept + total.audit_fail_rejected
        out["screen_audit"] = {
            "simulated": audited,
            "pass_kept": total.audit_pass_kept,
            "pass_rejected": total.audit_pass_rejected,
            "fail_kept": total.audit_fail_kept,
            "fail_rejected": total.audit_fail_rejected,
            # of the candidates that would hold, the share the screen rejected
            "false_reject_rate": total.audit_pass_rejected / passing if passing else None,
            # of the candidates that would fail, the share the screen spared the simulator
            "fail_rejected_rate": total.audit_fail_rejected / failing if failing else None,
        }
        # the same run without the audit's own simulations: what the screened engine costs
        own = total.cpu_s - total.audit_sim_cpu_s
        out["screen_audit"]["validated_per_s_2_cores_without_audit"] = (
            2 * total.success / own if own > 0 else None
        )
    return out
