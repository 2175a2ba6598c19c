"""The Foxglove layout shipped as docs/foxglove-layout.json, built with the SDK's layout types.

One 3D panel (the scene, seen from above), three plots (the formation errors, the closest
pair, the command ages) and a table of the events: what `zenform foxglove` serves and a
recorded run holds. Regenerate the file with `python -m zenform.viz.layout > docs/foxglove-layout.json`;
a test checks the shipped file is what this builds.
"""

from __future__ import annotations

import json

from .scene import ERRORS_TOPIC, EVENTS_TOPIC, LATENCY_TOPIC, SCENE_TOPIC


def layout_json() -> str:
    """The layout, as the JSON Foxglove imports (pretty-printed, stable)."""
    import foxglove.layouts as fl

    def plot(title: str, *paths: str) -> fl.SplitItem:
        return fl.SplitItem(proportion=1, content=fl.PlotPanel(
            title=title, config=fl.PlotConfig(paths=[fl.PlotSeries(value=p) for p in paths])))

    scene = fl.ThreeDeePanel(title="swarm", config=fl.ThreeDeeConfig(
        follow_mode="follow-none",
        camera_state=fl.ThreeDeeCameraState(distance=400.0, perspective=False, phi=0.0, target=(0.0, 0.0, 0.0)),
        topics={SCENE_TOPIC: fl.BaseRendererSceneUpdateTopicSettings(visible=True)}))
    side = fl.SplitContainer(direction="column", items=[
        plot("formation errors (m, rad)", f"{ERRORS_TOPIC}.radial_error_max_m", f"{ERRORS_TOPIC}.spacing_error_max_rad"),
        plot("closest pair (m)", f"{ERRORS_TOPIC}.min_pair_distance_m"),
        plot("command age (ms)", f"{LATENCY_TOPIC}.cmd_age_max_ms"),
        fl.SplitItem(proportion=1, content=fl.TablePanel(title="events", config=fl.TableConfig(topic_path=EVENTS_TOPIC))),
    ])
    root = fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=2, content=scene), fl.SplitItem(proportion=1, content=side)]))
    return json.dumps(json.loads(root.to_json()), indent=2, sort_keys=True) + "\n"


if __name__ == "__main__":
    print(layout_json(), end="")
