"""PX4 / ArduPilot mode encodings against the numbers the autopilots and MAVSDK use."""

from __future__ import annotations

import pytest

from fcfca_uav.mavlink import modes
from fcfca_uav.mavlink.codec import mav
from fcfca_uav.mavlink.modes import AutopilotFamily as AF
from fcfca_uav.mavlink.modes import FlightMode as FM
from fcfca_uav.mavlink.modes import VehicleClass as VC


def test_constants_match_the_dialect():
    assert modes.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED == mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert modes.MAV_MODE_FLAG_SAFETY_ARMED == mav.MAV_MODE_FLAG_SAFETY_ARMED
    assert modes.MAV_AUTOPILOT_PX4 == mav.MAV_AUTOPILOT_PX4 == 12
    assert modes.MAV_AUTOPILOT_ARDUPILOTMEGA == mav.MAV_AUTOPILOT_ARDUPILOTMEGA == 3


@pytest.mark.parametrize("mode,custom", [
    (FM.OFFBOARD, 6 << 16),                 # what MAVSDK's offboard plugin checks
    (FM.HOLD, (4 << 16) | (3 << 24)),       # AUTO.LOITER
    (FM.TAKEOFF, (4 << 16) | (2 << 24)),
    (FM.LAND, (4 << 16) | (6 << 24)),
    (FM.RTL, (4 << 16) | (5 << 24)),
    (FM.POSCTL, 3 << 16),
])
def test_px4_custom_mode_words(mode, custom):
    enc = modes.encode_mode(AF.PX4, VC.MULTIROTOR, mode, armed=True)
    assert enc.custom_mode == custom
    assert enc.base_mode == 1 | 128
    assert modes.decode_mode(AF.PX4, VC.FIXED_WING, enc.base_mode, custom) is mode


@pytest.mark.parametrize("vc,mode,number", [
    (VC.MULTIROTOR, FM.OFFBOARD, 4), (VC.MULTIROTOR, FM.HOLD, 5), (VC.MULTIROTOR, FM.LAND, 9),
    (VC.MULTIROTOR, FM.BRAKE, 17), (VC.MULTIROTOR, FM.RTL, 6),
    (VC.FIXED_WING, FM.OFFBOARD, 15), (VC.FIXED_WING, FM.HOLD, 12), (VC.FIXED_WING, FM.TAKEOFF, 13),
])
def test_ardupilot_mode_numbers(vc, mode, number):
    enc = modes.encode_mode(AF.ARDUPILOT, vc, mode, armed=False)
    assert enc.custom_mode == number and enc.base_mode == 1
    assert modes.decode_mode(AF.ARDUPILOT, vc, 1, number) is mode
    assert modes.set_mode_params(AF.ARDUPILOT, vc, mode) == (1.0, float(number), 0.0)


def test_copter_has_no_takeoff_mode_and_plane_has_no_brake():
    with pytest.raises(modes.ModeError, match="Copter"):
        modes.encode_mode(AF.ARDUPILOT, VC.MULTIROTOR, FM.TAKEOFF, armed=False)
    with pytest.raises(modes.ModeError, match="Plane"):
        modes.encode_mode(AF.ARDUPILOT, VC.FIXED_WING, FM.BRAKE, armed=False)


def test_decode_set_mode_as_mavsdk_sends_it():
    # MAVSDK: param1 = CUSTOM_MODE_ENABLED | armed, param2 = main mode, param3 = sub mode
    assert modes.decode_set_mode_params(AF.PX4, VC.MULTIROTOR, 129.0, 6.0, 0.0) is FM.OFFBOARD
    assert modes.decode_set_mode_params(AF.PX4, VC.MULTIROTOR, 1.0, 4.0, 3.0) is FM.HOLD
    # a non-AUTO main mode ignores param3
    assert modes.decode_set_mode_params(AF.PX4, VC.MULTIROTOR, 1.0, 6.0, 7.0) is FM.OFFBOARD
    assert modes.decode_set_mode_params(AF.ARDUPILOT, VC.MULTIROTOR, 1.0, 4.0, float("nan")) is FM.OFFBOARD
    with pytest.raises(modes.ModeError, match="CUSTOM_MODE_ENABLED"):
        modes.decode_set_mode_params(AF.PX4, VC.MULTIROTOR, 0.0, 6.0, 0.0)
    with pytest.raises(modes.ModeError):
        modes.decode_set_mode_params(AF.PX4, VC.MULTIROTOR, 1.0, 4.0, 77.0)
    with pytest.raises(modes.ModeError):
        modes.decode_set_mode_params(AF.PX4, VC.MULTIROTOR, 1.0, float("nan"), 0.0)
    with pytest.raises(modes.ModeError):
        modes.decode_set_mode_params(AF.ARDUPILOT, VC.FIXED_WING, 1.0, 99.0, 0.0)


@pytest.mark.parametrize("family", list(AF))
@pytest.mark.parametrize("vc", list(VC))
def test_round_trip_every_supported_mode(family, vc):
    for mode in modes.supported_modes(family, vc):
        p1, p2, p3 = modes.set_mode_params(family, vc, mode, armed=True)
        assert modes.decode_set_mode_params(family, vc, p1, p2, p3) is mode
        enc = modes.encode_mode(family, vc, mode, armed=False)
        assert modes.decode_mode(family, vc, enc.base_mode, enc.custom_mode) is mode
        assert modes.mode_name(family, vc, mode)


def test_detection_from_heartbeat_fields():
    assert modes.detect_autopilot(12) is AF.PX4
    assert modes.detect_autopilot(3) is AF.ARDUPILOT
    assert modes.detect_autopilot(8) is None
    assert modes.vehicle_class_from_mav_type(mav.MAV_TYPE_QUADROTOR) is VC.MULTIROTOR
    assert modes.vehicle_class_from_mav_type(mav.MAV_TYPE_FIXED_WING) is VC.FIXED_WING
    assert modes.vehicle_class_from_mav_type(mav.MAV_TYPE_GCS) is None
    assert modes.decode_mode(AF.PX4, VC.MULTIROTOR, 0, 6 << 16) is None  # no custom-mode flag


def test_mode_names():
    assert modes.mode_name(AF.PX4, VC.MULTIROTOR, FM.HOLD) == "AUTO.LOITER"
    assert modes.mode_name(AF.PX4, VC.MULTIROTOR, FM.OFFBOARD) == "OFFBOARD"
    assert modes.mode_name(AF.ARDUPILOT, VC.MULTIROTOR, FM.OFFBOARD) == "GUIDED"
    assert modes.mode_name(AF.ARDUPILOT, VC.FIXED_WING, FM.HOLD) == "LOITER"
