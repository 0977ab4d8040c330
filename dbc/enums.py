"""The enumerations of the DBC's value tables (VAL_), and the receiver's ``Status``.

Plain ``IntEnum`` classes, no cantools: the supervisor and the nodes name states, faults and
requests without loading the codec. ``ENUM_SIGNALS`` says which enum mirrors which value
table (``tests/dbc`` hold them equal to the DBC).
"""

from __future__ import annotations

import enum


class Status(enum.IntEnum):
    """Outcome of ``Receiver.decode``; only ``OK`` means "use it"."""

    OK = 0
    CRC_ERROR = 1
    COUNTER_REPEAT = 2
    COUNTER_JUMP = 3
    WRONG_LENGTH = 4
    UNKNOWN_ID = 5
    OUT_OF_RANGE = 6
    NOT_FINITE = 7
    AUTH_ERROR = 8  # SecOC: the MAC does not verify with the rebuilt freshness value
    NO_FRESHNESS = 9  # SecOC: no freshness value yet (no SECOC_SYNC adopted)


class ControllerState(enum.IntEnum):
    """``CTRL_STATUS.state`` (VAL_ table)."""

    INIT = 0
    READY = 1
    ARMED = 2
    RUNNING = 3
    STOPPING = 4
    SAFE = 5
    FAULT = 6


class FaultCode(enum.IntEnum):
    """``CTRL_STATUS.fault_code`` (VAL_ table)."""

    NONE = 0
    RX_TIMEOUT = 1
    E2E_ERROR = 2
    OVERRUN = 3
    POSITION_LIMIT = 4
    PRESSURE_LIMIT = 5
    SENSOR_FAULT = 6
    NOT_FINITE = 7
    OPERATOR_STOP = 8
    INTERNAL = 9
    SUPPLY_LOW = 10
    RX_JITTER = 11
    LOG_WRITE = 12  # the run's log could not be written (disk full)
    TRACKING_ERROR = 13
    SECOND_CONTROLLER = 14  # another controller's frames on the bus (bench.intake)
    SESSION_REFUSED = 15  # the valve does not take this controller's SecOC session


class ValveMode(enum.IntEnum):
    """``VALVE_CMD.mode`` (VAL_ table)."""

    NORMAL = 0
    HOLD = 1
    FAILSAFE = 2


class SensorStatus(enum.IntEnum):
    """``status`` of ``POS_FB``, ``PRES_FB`` and ``PRES_TANK_FB`` (VAL_ tables)."""

    OK = 0
    NOT_READY = 1
    OUT_OF_RANGE = 2
    FAULT = 3


class SimMode(enum.IntEnum):
    """``SIM_STATUS.mode`` (VAL_ table)."""

    STOPPED = 0
    RUNNING = 1
    PAUSED = 2
    FAULT = 3


class PlantModel(enum.IntEnum):
    """``SIM_STATUS.plant_model`` (VAL_ table)."""

    CONTROL_MODEL = 0
    FULL_MODEL = 1


class OperatorRequest(enum.IntEnum):
    """``OPERATOR_CMD.request`` (VAL_ table)."""

    NONE = 0
    ARM = 1
    STOP = 2
    RESET = 3


class ParamResult(enum.IntEnum):
    """``PARAM_ACK.ack_result`` (VAL_ table): the controller's answer to a PARAM_SET."""

    ACCEPTED = 0
    OUT_OF_BOUNDS = 1
    WRONG_STATE = 2
    AUTH_ERROR = 3
    UNKNOWN_PARAM = 4
    NO_FRESHNESS = 5
    NOT_FINITE = 6


#: Which enum mirrors which DBC VAL_ table (the tests hold them equal).
ENUM_SIGNALS: tuple[tuple[str, str, type[enum.IntEnum]], ...] = (
    ("CTRL_STATUS", "state", ControllerState),
    ("CTRL_STATUS", "fault_code", FaultCode),
    ("VALVE_CMD", "valve_mode", ValveMode),
    ("POS_FB", "pos_status", SensorStatus),
    ("PRES_FB", "pres_status", SensorStatus),
    ("PRES_TANK_FB", "tank_status", SensorStatus),
    ("SIM_STATUS", "sim_mode", SimMode),
    ("SIM_STATUS", "plant_model", PlantModel),
    ("OPERATOR_CMD", "request", OperatorRequest),
    ("PARAM_ACK", "ack_result", ParamResult),
)
