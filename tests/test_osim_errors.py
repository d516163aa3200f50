"""Bad OpenSim models give one clear ModelError naming the file and what is wrong."""

from __future__ import annotations

from pathlib import Path

import pytest

from ddid_jax.errors import ModelError
from ddid_jax.model.osim import load_osim, load_osim_spec

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
GAIT = DATA / "OpenSimGait2354_Walk" / "subject01" / "subject01_simbody.osim"


def _tiny_model(joint: str) -> str:
    return f"""<?xml version="1.0" encoding="UTF-8" ?>
<OpenSimDocument Version="40000">
  <Model name="tiny">
    <Ground name="ground"/>
    <gravity>0 -9.80665 0</gravity>
    <BodySet name="bodyset"><objects>
      <Body name="pelvis"><mass>10</mass><mass_center>0 0 0</mass_center><inertia>1 1 1 0 0 0</inertia></Body>
    </objects></BodySet>
    <JointSet name="jointset"><objects>
      <{joint} name="ground_pelvis">
        <socket_parent_frame>/ground</socket_parent_frame>
        <socket_child_frame>/bodyset/pelvis</socket_child_frame>
        <coordinates><Coordinate name="a"/><Coordinate name="b"/><Coordinate name="c"/></coordinates>
      </{joint}>
    </objects></JointSet>
  </Model>
</OpenSimDocument>
"""


def test_unsupported_joint_type(tmp_path):
    p = tmp_path / "ellipsoid.osim"
    p.write_text(_tiny_model("EllipsoidJoint"))
    with pytest.raises(ModelError) as e:
        load_osim(p)
    msg = str(e.value)
    assert str(p) in msg and "ground_pelvis" in msg and "EllipsoidJoint" in msg
    assert "\n" not in msg


def test_model_without_feet(tmp_path):
    """A supported joint type parses; a model with no foot bodies is refused clearly."""
    p = tmp_path / "gimbal.osim"
    p.write_text(_tiny_model("GimbalJoint"))
    with pytest.raises(ModelError, match="no foot body for side 'r'"):
        load_osim_spec(p)


def test_missing_file_and_old_format(tmp_path):
    with pytest.raises(ModelError, match="file not found"):
        load_osim(tmp_path / "nope.osim")
    old = tmp_path / "old.osim"
    old.write_text(_tiny_model("GimbalJoint").replace('Version="40000"', 'Version="30000"'))
    with pytest.raises(ModelError, match="older than 4.0"):
        load_osim(old)
    bad = tmp_path / "bad.osim"
    bad.write_text("<OpenSimDocument><Model")
    with pytest.raises(ModelError, match="not a valid XML"):
        load_osim(bad)


@pytest.mark.shared
@pytest.mark.skipif(not GAIT.is_file(), reason=f"../shared/data not found at {DATA}")
def test_real_model_with_unsupported_joint(tmp_path):
    text = GAIT.read_text().replace('<CustomJoint name="knee_r">', '<EllipsoidJoint name="knee_r">', 1)
    p = tmp_path / "broken.osim"
    # make the tag pair consistent: replace the knee_r joint's closing tag
    head, _, tail = text.partition('<EllipsoidJoint name="knee_r">')
    body, sep, rest = tail.partition("</CustomJoint>")
    p.write_text(head + '<EllipsoidJoint name="knee_r">' + body + "</EllipsoidJoint>" + rest)
    with pytest.raises(ModelError) as e:
        load_osim(p)
    assert "knee_r" in str(e.value) and "EllipsoidJoint" in str(e.value) and str(p) in str(e.value)
