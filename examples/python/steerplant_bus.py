"""The steerplant plant bus seen from Python: ctypes mirrors of the #[repr(C)] payloads in
rt-core/src/bus/payload.rs and a reader for their iceoryx2 blackboards (PyPI `iceoryx2`,
the version of the crate steerplant uses).

Each topic is the blackboard service `<prefix>/<topic>` with u64 keys 0..WRITER_SLOTS, one
entry per writer slot (see rt-core/src/bus/mod.rs); the newest value is the entry with the
highest `seq`. iceoryx2 checks each value type's name, size and alignment when an entry is
opened, so a layout here that drifted from Rust's is refused, not misread.
"""

import ctypes
import time
from ctypes import c_double, c_int64, c_uint8, c_uint16, c_uint32, c_uint64

import iceoryx2 as iox2

HISTORY = 8
WRITER_SLOTS = 8


def _payload(rust_name, fields):
    """A ctypes Structure whose iceoryx2 type name is `rust_name`."""
    cls = type(rust_name.split("::")[-1], (ctypes.Structure,), {"_fields_": fields})
    cls.type_name = staticmethod(lambda: rust_name)
    return cls


def _f64(names):
    return [(n, c_double) for n in names.split()]


DriverCommand = _payload(
    "steerplant::DriverCommand",
    [("step", c_uint64), ("seq", c_uint64)]
    + _f64("steering_torque external_request vehicle_speed_override")
    + [
        ("external_enable", c_uint8),
        ("speed_override_valid", c_uint8),
        ("alive", c_uint8),
        ("link_lost", c_uint8),
        ("can_faults", c_uint16),
        ("road_friction_valid", c_uint8),
        ("_pad", c_uint8),
        ("rx_time_ns", c_uint64),
        ("road_friction", c_double),
    ],
)

EpasState = _payload(
    "steerplant::EpasStatePayload",
    [("step", c_uint64), ("seq", c_uint64)]
    + _f64(
        "swa swa_rate torsion_bar_torque rack_position rack_velocity rack_force "
        "motor_speed motor_torque"
    )
    + [("source_rx_time_ns", c_uint64), ("vehicle_speed", c_double), ("boundary_step", c_uint64)]
    + _f64("boundary_rack_velocity boundary_vehicle_speed boundary_rack_position")
    + [
        ("flags", c_uint64),
        ("history_len", c_uint64),
        ("history_step", c_uint64 * HISTORY),
        ("history_rack_velocity", c_double * HISTORY),
        ("history_vehicle_speed", c_double * HISTORY),
        ("history_rack_position", c_double * HISTORY),
        ("tick_scheduled_ns", c_uint64),
        ("boundary_road_friction", c_double),
        ("history_road_friction", c_double * HISTORY),
    ],
)

ChassisState = _payload(
    "steerplant::ChassisStatePayload",
    [("step", c_uint64), ("seq", c_uint64)]
    + _f64(
        "tie_rod_force yaw_rate lateral_velocity lateral_acceleration road_wheel_angle_left "
        "road_wheel_angle_right rack_position vehicle_speed power_bond_energy"
    )
    + [(n, c_uint64) for n in "epas_boundary_step overruns lost_steps flags history_len".split()]
    + [
        ("history_step", c_uint64 * HISTORY),
        ("history_tie_rod_force", c_double * HISTORY),
        ("history_energy", c_double * HISTORY),
    ],
)

PlantStatus = _payload(
    "steerplant::PlantStatusPayload",
    [("step", c_uint64), ("seq", c_uint64), ("mode", c_uint32), ("fault_bits", c_uint32)]
    + [
        (n, c_uint64)
        for n in (
            "epas_overruns chassis_overruns stale_chassis_steps epas_ticks stale_chassis_total "
            "grid_start_ns period_ns chassis_ratio"
        ).split()
    ]
    + [("energy_residual", c_double), ("epas_pid", c_uint64), ("grid_offset_ns", c_int64)],
)

TOPICS = {
    "driver_command": DriverCommand,
    "epas_state": EpasState,
    "chassis_state": ChassisState,
    "plant_status": PlantStatus,
}


class Topic:
    """A reader of one topic's blackboard."""

    def __init__(self, node, prefix, topic, wait_s=10.0):
        self.payload = TOPICS[topic]
        name = iox2.ServiceName.new(f"{prefix}/{topic}")
        # The plant creates the service when it starts: wait for it a while.
        deadline = time.monotonic() + wait_s
        while True:
            try:
                service = node.service_builder(name).blackboard_opener(c_uint64).open()
                break
            except iox2.BlackboardOpenError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)
        self._reader = service.reader_builder().create()
        self._service = service
        self._entries = [
            self._reader.entry(c_uint64(k), self.payload) for k in range(WRITER_SLOTS)
        ]

    def read(self):
        """The newest value (seq 0: never written)."""
        values = [e.get().decode_as(self.payload) for e in self._entries]
        return max(values, key=lambda v: v.seq)


def open_node():
    iox2.set_log_level_from_env_or(iox2.LogLevel.Error)
    return iox2.NodeBuilder.new().create(iox2.ServiceType.Ipc)
