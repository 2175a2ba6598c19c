"""The two Foxglove scenes are encoders of one content (`zenform.logs.scene_content`), and
the logs' bytes did not change when they became so."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest

pytest.importorskip("foxglove")

from protocol import Keys  # noqa: E402
from tests.zenform_tests.test_heading_scene import HEADING, _goals, _state  # noqa: E402
from zenform.logs.foxglove import SceneBuilder, scene_update  # noqa: E402
from zenform.logs.reader import read_messages  # noqa: E402
from zenform.logs.scene_content import scene_content  # noqa: E402
from zenform.viz.scene import SCENE_TOPIC, LogViews, SwarmScene  # noqa: E402

LOG = Path(__file__).resolve().parents[1] / "data" / "point_before_models_81ade67.mcap"
# sha256 of the JSON scenes built before the two builders shared their content
JSON_SCENES_OF_LOG = "5c7efb3cda7c88acade72fbf3b222eeeb1a5efbbeadf3aa977e78e25c75a0c9f"
JSON_SCENE_WITH_HEADINGS = "bd242c50653f04bc9c59e6340b9443ddfc6a28f6fe07705b1dffc8d939549f92"


def test_a_recorded_runs_foxglove_channels_are_rebuilt_byte_for_byte():
    """The protobuf scene and JSON panels a real run recorded (at 81ade67) come out of today's LogViews."""
    messages = list(read_messages(LOG))
    logged = [(m.topic, bytes(m.data)) for m in messages if m.topic.startswith("/")]
    views = LogViews(Keys())
    built = [(r[0], r[2]) for m in messages if not m.topic.startswith("/")
             for r in views.observe(m.topic, bytes(m.data), m.log_time_ns)]
    assert any(t == SCENE_TOPIC for t, _ in logged) and built == logged


def test_the_json_scene_bytes_are_unchanged():
    builder = SceneBuilder()
    scenes = [r[0] for m in read_messages(LOG) if not m.topic.startswith("/")
              if (r := builder.observe(m.topic, bytes(m.data), m.log_time_ns)) is not None]
    assert len(scenes) == 2 and hashlib.sha256(b"".join(scenes)).hexdigest() == JSON_SCENES_OF_LOG
    one = json.dumps(scene_update(_state(HEADING), _goals(), 123_456_789), separators=(",", ":"), allow_nan=False)
    assert hashlib.sha256(one.encode()).hexdigest() == JSON_SCENE_WITH_HEADINGS


def test_the_json_scene_is_the_content_rounded():
    """Robots (lost, absent, with headings), target and formation: the JSON scene's places, sizes and
    colours are the content's, rounded; the live scene's content adds trails and says who is lost or gone."""
    state = _state(HEADING)
    content = scene_content(state, _goals())
    js = scene_update(state, _goals(), 123_456_789)["entities"]
    assert [e.id for e in content] == [e["id"] for e in js] == ["robots", "target", "formation"]
    for e, j in zip(content, js, strict=True):
        assert [(round(s.x, 4), round(s.y, 4), round(s.diameter, 4), s.color) for s in e.spheres] == [
            (s["pose"]["position"]["x"], s["pose"]["position"]["y"], s["size"]["x"], tuple(s["color"][c] for c in "rgba"))
            for s in j["spheres"]]
        assert [(round(a.x, 4), a.color) for a in e.arrows] == [
            (a["pose"]["position"]["x"], tuple(a["color"][c] for c in "rgba")) for a in j["arrows"]]
        assert [[(round(x, 4), round(y, 4)) for x, y in line.points] for line in e.lines] == [
            [(p["x"], p["y"]) for p in line["points"]] for line in j["lines"]]
    assert [t["text"] for t in js[0]["texts"]] == list("0123")
    live = scene_content(state, _goals(), trail=[state.pos - 1.0], status_labels=True)
    assert [t.text for t in live[0].texts] == ["0", "1", "2 lost", "3"]  # 3 is alive, its body off the plane
    assert live[-1].id == "trails" and len(live[-1].lines) == 3  # robot 3 is off the plane
    view = SwarmScene(Keys())
    view.on_state(state)
    assert view.scene(1) is not None
