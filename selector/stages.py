"""The route as the selector sees it: behaviour stages, each with a ramp into it.

Every strategy is one sequence of :class:`Stage` values along route ``s``; only where stages
start and how the car is blended into them differ. A stage is a behaviour with

- ``anchor``: from here on the behaviour is fully in control (coefficient 1);
- ``ramp_start``: from here the previous stage's behaviour is blended towards it,
  ``c = (s - ramp_start) / (anchor - ramp_start)``, which is the paper's ``1 - d / L`` with ``d``
  the distance to the anchor and ``L`` the ramp length (the Turn Distance or the Interpolation
  Distance); ``ramp_start == anchor`` is a plain switch.

Ramps never reach back past the previous stage's anchor: where two behaviours are closer than a
ramp length, the ramp is shortened to start there, and ``c`` is rescaled over the shorter ramp,
so it still rises from exactly 0 and the commanded speed stays continuous (unshortened, the
coefficient is exactly the paper's formula).

How each strategy places the stages (windows from ``selector.behaviors.behavior_windows``):

- basic, interface: one stage per window, ``anchor = ramp_start = window start``.
- transition: a Transition stage takes the last ``Transition Distance`` of the Follow Lane
  window before a turn window (``transition_before``), never reaching back past that window's
  start; plain switches.
- interpolation: the ramp into a turn or crossing ends at its window start (where its training
  data began), ``[window start - L, window start]``, ``c = 1 - d / L`` with ``d`` the distance
  to the next behaviour (its window) and ``L`` the Turn Distance (coefficient ``turn_distance``,
  the paper's choice) or the Interpolation Distance (``interpolation_distance``); the next
  network is fully in control from its window on, where basic would switch.
- hybrid: the transition strategy's Transition stages, blended into: the ramp into a Transition
  stage ends at its start (``d_transition = d_next - Transition Distance``, the paper's words,
  with ``d_next`` the distance to the turn window), of the mode's length (TD or D); the ramp
  from Transition into the turn is the interpolation strategy's.
- Stop (interpolating strategies, both modes): the ramp is the Stop window and the anchor is the
  destination itself, so the car is blended into standing still exactly at the goal.
- Follow Lane after a turn or crossing: a plain switch in every strategy (blending into it would
  mean speeding up before the turn is done).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable, Sequence

from .behaviors import Behavior, BehaviorWindow
from .selector_config import CoefficientMode, SelectorConfig

__all__ = ["Stage", "build_stages", "interpolation_coefficient", "stage_index_at"]


def interpolation_coefficient(distance: float, length: float) -> float:
    """The paper's coefficient ``1 - distance / length`` inside ``length``, 0 outside, 1 at or
    past the behaviour (``length`` is the Turn Distance or the Interpolation Distance)."""
    if length <= 0 or distance <= 0:
        return 1.0 if distance <= 0 else 0.0
    return 0.0 if distance >= length else 1.0 - distance / length


@dataclass(frozen=True)
class Stage:
    behavior: Behavior
    s_start: float  # where the stage's window (or Transition zone) begins
    s_end: float
    anchor: float  # fully in control from here (s_start <= anchor <= s_end, Stop: the goal)
    ramp_start: float  # blending from the previous stage starts here (<= anchor)
    window: int  # index of the BehaviorWindow it comes from
    hold_limit: float  # interface strategy: the previous behaviour is never held past this

    def coefficient(self, s: float) -> float:
        """Blend towards this stage at ``s`` (0 before its ramp, 1 from its anchor)."""
        if s >= self.anchor:
            return 1.0
        if s <= self.ramp_start:
            return 0.0
        return (s - self.ramp_start) / (self.anchor - self.ramp_start)


def _hold_limit(window: BehaviorWindow) -> float:
    """The route forces the handover at the instruction (the turn geometry starts there);
    Follow Lane and Stop windows only by their end."""
    ins = window.instruction
    if ins is None or window.behavior is Behavior.STOP:
        return window.s_end
    return min(max(ins.s_start, window.s_start), window.s_end)


def build_stages(windows: Sequence[BehaviorWindow], config: SelectorConfig,
                 transition_distance: Callable[[int], float] = lambda j: 0.0) -> list[Stage]:
    """The stages of ``config.strategy`` over ``windows``. ``transition_distance(j)`` is the
    Transition Distance to use before window ``j`` (latched or from the current speed)."""
    blend = config.interpolates
    td_mode = config.coefficient is CoefficientMode.TURN_DISTANCE
    ramp_length = config.turn_distance if td_mode else float(config.interpolation_distance or 0.0)
    # Both modes ramp into a behaviour before its window: "the distance to the next driving
    # behavior" is to where it begins, and during the ramp "the next network must handle inputs
    # outside its training data" (the approach, not its own window).
    stages: list[Stage] = []
    for j, w in enumerate(windows):
        prev_anchor = stages[-1].anchor if stages else w.s_start
        if (config.has_transition and j > 0 and w.behavior in config.transition_before
                and windows[j - 1].behavior is Behavior.FOLLOW_LANE):
            zone = max(w.s_start - transition_distance(j), windows[j - 1].s_start, prev_anchor)
            if zone < w.s_start:
                ramp = max(zone - ramp_length, prev_anchor) if blend else zone
                if stages[-1].s_start >= zone:  # the Transition takes the whole Follow Lane window
                    stages.pop()
                else:
                    stages[-1] = replace(stages[-1], s_end=zone)
                stages.append(Stage(Behavior.TRANSITION, zone, w.s_start, zone, ramp, j,
                                    hold_limit=w.s_start))
                prev_anchor = zone
        anchor = ramp = w.s_start
        if blend and stages and w.behavior is not Behavior.FOLLOW_LANE:
            # Stop too takes control at its window's start: with its anchor at the goal a turn
            # network kept steering through the Stop window after a turn close to the goal,
            # on a straight it was never trained on (the paper-preset campaign's failures).
            ramp = max(w.s_start - ramp_length, prev_anchor)
        stages.append(Stage(w.behavior, w.s_start, w.s_end, anchor, ramp, j, _hold_limit(w)))
    return stages


def stage_index_at(stages: Sequence[Stage], s: float) -> int:
    """The stage in control at ``s``: the last one whose anchor is at or before ``s``."""
    k = 0
    for i, stage in enumerate(stages):
        if stage.anchor <= s:
            k = i
        else:
            break
    return k
