"""Tests of keyframe_lfd.backends.metaworld.settings: the settings' groups and flat names."""

from __future__ import annotations

import dataclasses

import pytest

from keyframe_lfd.backends.metaworld.settings import (
    SETTINGS,
    DemonstrationSettings,
    ExecutionSettings,
    ExtractionSettings,
    MetaWorldConfig,
)


def test_metaworld_settings_parse_to_their_fields_types():
    got = MetaWorldConfig.parse("frame_rule=contact, bias=0.05,max_tries=3")
    assert got == {"frame_rule": "contact", "bias": 0.05, "max_tries": 3}
    assert type(got["max_tries"]) is int and type(got["bias"]) is float
    config = MetaWorldConfig.from_settings(got)
    assert MetaWorldConfig.from_settings(config.changed()) == config
    assert MetaWorldConfig().changed() == {}
    for text, message in (
        ("frame_rule", "expected KEY=VALUE"),
        ("radius=0.01", "unknown 'radius'"),
        ("max_tries=2.5", "max_tries must be an integer"),
        ("keyframes=own", "keyframes: expected 'each' or 'aligned'"),
    ):
        with pytest.raises(ValueError, match=message):
            MetaWorldConfig.parse(text)


def test_a_misspelt_option_or_an_impossible_value_raises():
    with pytest.raises(ValueError, match="success: expected 'any' or 'end'"):
        MetaWorldConfig.from_settings({"success": "ANY"})
    with pytest.raises(ValueError, match="bias_rule: expected 'nearest' or 'all'"):
        MetaWorldConfig.from_settings({"bias_rule": "second"})
    with pytest.raises(ValueError, match=r"bias_jitter: expected a number in \[0, 1\]"):
        MetaWorldConfig.from_settings({"bias_jitter": 1.5})
    with pytest.raises(ValueError, match="bias_direction: expected one of"):
        MetaWorldConfig.from_settings({"bias_direction": "up"})
    with pytest.raises(ValueError, match="keyframes: expected 'each' or 'aligned'"):
        MetaWorldConfig.from_settings({"keyframes": "own"})
    with pytest.raises(ValueError, match="contact_radius: expected a distance >= 0 m"):
        MetaWorldConfig.from_settings({"contact_radius": -0.01})
    with pytest.raises(ValueError, match="contact_radius"):
        MetaWorldConfig.from_settings({"contact_radius": float("nan")})


def test_a_run_records_every_setting_flat_in_the_order_it_always_did():
    # the defaults as the committed runs' config.json list them under "metaworld"
    assert list(MetaWorldConfig().to_settings().items()) == [
        ("max_linear_speed", 0.5),
        ("min_segment_time", 0.1),
        ("settle_steps", 3),
        ("max_settle_steps", 40),
        ("rest_speed", 0.001),
        ("final_steps", 10),
        ("offset_gain", 0.1),
        ("max_offset", 0.05),
        ("max_reset_steps", 40),
        ("object_rest", 0.0001),
        ("hold_steps", 10),
        ("max_hold_steps", 60),
        ("path_tolerance", 0.01),
        ("min_gap", 4),
        ("grip_change", 0.2),
        ("min_grip_run", 20),
        ("max_grip_wait", 30),
        ("frame_rule", "distance"),
        ("contact_radius", 0.01),
        ("bias", 0.03),
        ("bias_rule", "all"),
        ("bias_jitter", 1.0),
        ("bias_direction", "up_towards_robot"),
        ("success", "any"),
        ("max_tries", 20),
        ("keyframes", "each"),
        ("align_grip_scale", 0.05),
    ]
    # each setting is a field of exactly one group
    groups = (ExecutionSettings, ExtractionSettings, DemonstrationSettings)
    names = [f.name for group in groups for f in dataclasses.fields(group)]
    assert len(names) == len(set(names)) and set(names) == set(SETTINGS)


def test_flat_settings_reach_their_groups_and_come_back():
    config = MetaWorldConfig.from_settings(
        {"success": "end", "bias": 0.05, "frame_rule": "contact"}
    )
    assert config.execution == ExecutionSettings(success="end")
    assert config.extraction == ExtractionSettings(frame_rule="contact")
    assert config.demonstrations == DemonstrationSettings(bias=0.05)
    # changed in the settings' order, whatever the order given
    assert list(config.changed().items()) == [
        ("frame_rule", "contact"),
        ("bias", 0.05),
        ("success", "end"),
    ]
    assert MetaWorldConfig.from_settings(config.to_settings()) == config
    assert MetaWorldConfig().replace(bias=0.05).replace(frame_rule="contact", success="end") == (
        config
    )
    with pytest.raises(ValueError, match=r"^metaworld: unknown \['biass'\]"):
        config.replace(biass=0.05)
    with pytest.raises(ValueError, match="^bias_rule: expected 'nearest' or 'all'"):
        config.replace(bias_rule="second")
    record = {"config": config.to_settings(), "version": "3.1.1"}
    assert MetaWorldConfig.recorded_changes(record) == config.changed()
    # a record from before a setting existed ran with its default; no record, no changes
    del record["config"]["align_grip_scale"]
    assert MetaWorldConfig.recorded_changes(record) == config.changed()
    assert MetaWorldConfig.recorded_changes(None) == MetaWorldConfig.recorded_changes({}) == {}
    with pytest.raises(ValueError, match=r"^metaworld: unknown \['execution'\]; expected some"):
        MetaWorldConfig.from_settings({"execution": ExecutionSettings()})
