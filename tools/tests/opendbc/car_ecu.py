"""openpilot's car code (opendbc, PyPI) as the lane-keeping ECU on the running plant.

The plant (`steerplant run --can udp:PLANT,ECU --set can.profile=...`) is the car's EPS;
this script is the rest of the car on the other end of the same frames (one SocketCAN
`struct can_frame` per UDP datagram, see io-can/src/udp.rs):
- opendbc's CarInterface parses the plant's EPS frames into a CarState, and its
  CarController turns a commanded torque profile into the car's steering frames, which go
  to the plant;
- the panda's safety rules (opendbc/safety, compiled here from its C headers with cffi) see
  the plant's frames as RX and CarController's as TX;
- the simulator's side: DRIVER_TORQUE frames of the plant's own dialect (CRC-8/SAE-J1850,
  io-can/src/e2e.rs), with a driver-torque pulse.
One fault is injected: a request frame with a broken checksum while the request is active.
Writes a JSON report (argv: plant_addr ecu_addr profile report.json [duration_s]).
"""
import json
import os
import socket
import struct
import subprocess
import sys
import tempfile
import time

from cffi import FFI

import opendbc
from opendbc.can import CANPacker
from opendbc.car import gen_empty_fingerprint, structs
from opendbc.car.structs import CarParams
from opendbc.safety import LEN_TO_DLC

PLANT, ECU, PROFILE, REPORT = sys.argv[1:5]
DURATION = float(sys.argv[5]) if len(sys.argv) > 5 else 9.0
DT = 0.01  # opendbc's DT_CTRL: CarController runs at 100 Hz

if PROFILE == "toyota_tss2":
  from opendbc.car.toyota.interface import CarInterface
  from opendbc.car.toyota.values import CAR, STEER_THRESHOLD
  CANDIDATE = CAR.TOYOTA_COROLLA_TSS2
  REQUEST, EPS_FRAMES = 0x2E4, (0x260, 0x25, 0x262)
  TORQUE_FRAME, ANGLE_FRAME, ANGLE_LSB = 0x260, 0x260, 0.0573
  DRIVER_NM_PER_UNIT = 0.01  # the profile's assumption (io-can/src/profile/toyota.rs)
elif PROFILE == "hyundai_classic":
  from opendbc.car.hyundai.interface import CarInterface
  from opendbc.car.hyundai.values import CAR
  CANDIDATE = CAR.KIA_STINGER
  REQUEST, EPS_FRAMES = 0x340, (0x251, 0x381, 0x2B0)
  TORQUE_FRAME, ANGLE_FRAME, ANGLE_LSB = 0x251, 0x2B0, 0.1
  STEER_THRESHOLD = 150
  DRIVER_NM_PER_UNIT = 0.01
else:
  sys.exit(f"unknown profile {PROFILE}")

STEERING_STATE = 0x200  # the plant's own dialect: SS_SWA, 0.05 deg, every EPAS tick
DRIVER_TORQUE = 0x100


def addr(s):
  host, port = s.rsplit(":", 1)
  return host, int(port)


def crc8_j1850(data):
  crc = 0xFF
  for b in data:
    crc ^= b
    for _ in range(8):
      crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
  return crc ^ 0xFF


def driver_torque_frame(counter, nm):
  raw = max(-32768, min(32767, round(nm * 1000)))
  body = bytes([counter & 0xF]) + struct.pack("<h", raw)
  crc = crc8_j1850(bytes([DRIVER_TORQUE & 0xFF]) + body)
  return DRIVER_TORQUE, bytes([crc]) + body


def wire(address, data):
  return struct.pack("=IB3x8s", address, len(data), bytes(data))


def unwire(w):
  address, n, data = struct.unpack("=IB3x8s", w)
  return address & 0x1FFFFFFF, data[:n]


# ---- the panda's safety, compiled from opendbc's headers
def load_safety():
  here = os.path.dirname(os.path.abspath(__file__))
  root = os.path.dirname(os.path.dirname(opendbc.__file__))
  so = os.path.join(tempfile.mkdtemp(), "panda_safety.so")
  subprocess.check_call(["cc", "-fPIC", "-shared", "-std=gnu11", "-Wall", "-Wextra", "-Werror",
                         "-Wno-pointer-to-int-cast", "-nostdlib", "-fno-builtin", "-I", root,
                         os.path.join(here, "panda_safety.c"), "-o", so])
  ffi = FFI()
  ffi.cdef("""
  typedef struct {
    unsigned char fd : 1;
    unsigned char bus : 3;
    unsigned char data_len_code : 4;
    unsigned char rejected : 1;
    unsigned char returned : 1;
    unsigned char extended : 1;
    unsigned int addr : 29;
    unsigned char checksum;
    unsigned char data[64];
  } CANPacket_t;
  """, packed=True)
  ffi.cdef("""
  bool safety_rx_hook(CANPacket_t *msg);
  bool safety_tx_hook(CANPacket_t *msg);
  int set_safety_hooks(uint16_t mode, uint16_t param);
  void set_timer(uint32_t t);
  void set_controls_allowed(bool c);
  bool get_controls_allowed(void);
  void tick(void);
  int rx_checks_failure(void);
  int rx_check_addr(int i);
  """)
  return ffi, ffi.dlopen(so)


def packet(ffi, address, data, bus=0):
  p = ffi.new("CANPacket_t *")
  p[0].extended = 1 if address >= 0x800 else 0
  p[0].addr = address
  p[0].data_len_code = LEN_TO_DLC[len(data)]
  p[0].bus = bus
  p[0].data = bytes(data)
  return p


# The rest of the car at 50 km/h with cruise engaged (Toyota: from 0.5 s, toyota_values):
# every other message CarState reads,
# packed by opendbc (checksums, counters) with these values, all others zero.
TOYOTA_VALUES = {
  "WHEEL_SPEEDS": {f"WHEEL_SPEED_{w}": 50.0 for w in ("FL", "FR", "RL", "RR")},
  "PCM_CRUISE": {"CRUISE_ACTIVE": 1, "GAS_RELEASED": 1, "CRUISE_STATE": 8},
  "PCM_CRUISE_2": {"MAIN_ON": 1, "SET_SPEED": 60},
  "GEAR_PACKET": {"GEAR": 0},
}
HYUNDAI_VALUES = {
  "WHL_SPD11": {f"WHL_SPD_{w}": 50.0 for w in ("FL", "FR", "RL", "RR")},
  "SCC12": {"ACCMode": 1}, "SCC11": {"MainMode_ACC": 1},
}
# The messages the panda's Hyundai safety checks besides the plant's MDPS12 (its RX checks in
# opendbc/safety/modes/hyundai.h): sent even where CarState does not read them.
HYUNDAI_PANDA_RX = ("EMS16", "WHL_SPD11", "TCS13", "CLU11", "SCC12")


def hyundai_seal(a, d, n):
  """Frame `n` of the rest of the car's Hyundai message `a`: the counter and checksum where
  the panda checks them (hyundai.h: hyundai_get_counter, hyundai_get_checksum,
  hyundai_compute_checksum). opendbc's CANPacker has no Hyundai classic-CAN checksums: its
  car code fills them per message (hyundaican.py), and only for what it sends."""
  d = bytearray(d)
  if a == 0x260:    # EMS16: counter 2 bits at byte 7 bits 4-5, checksum byte 7 low nibble
    d[7] = (d[7] & 0xCF) | ((n % 4) << 4)
  elif a == 0x386:  # WHL_SPD11: counter split over bytes 1 and 3 (top 2 bits each)
    c = n % 16
    d[1] = (d[1] & 0x3F) | ((c & 3) << 6)
    d[3] = (d[3] & 0x3F) | ((c >> 2) << 6)
  elif a == 0x394:  # TCS13: counter 3 bits at byte 1 bits 5-7
    d[1] = (d[1] & 0x1F) | ((n % 8) << 5)
  elif a == 0x421:  # SCC12: counter byte 7 low nibble
    d[7] = (d[7] & 0xF0) | (n % 16)
  elif a == 0x4F1:  # CLU11: counter byte 3 high nibble
    d[3] = (d[3] & 0x0F) | ((n % 16) << 4)
  if a == 0x386:
    bits = sum((d[i] >> j) & 1 for i in range(8) for j in range(8) if not (i in (1, 3, 5, 7) and j >= 6))
    cs = (bits ^ 9) & 15
    d[5] = (d[5] & 0x3F) | ((cs & 3) << 6)
    d[7] = (d[7] & 0x3F) | ((cs >> 2) << 6)
  elif a in (0x260, 0x394, 0x421):
    total = 0
    for i in range(8):
      if a == 0x394 and i == 7:
        continue
      b = d[i]
      if (a, i) in ((0x260, 7), (0x394, 6), (0x421, 7)):
        b &= 0x0F if a == 0x421 else 0xF0
      total += (b % 16) + (b // 16)
    cs = (16 - total % 16) % 16
    if a == 0x260:
      d[7] = (d[7] & 0xF0) | cs
    elif a == 0x394:
      d[6] = (d[6] & 0xF0) | cs
    else:
      d[7] = (d[7] & 0x0F) | (cs << 4)
  return bytes(d)


def hyundai_values(frame):
  """The Hyundai driver engages cruise as the panda wants it for controls to be allowed: the
  cruise main button (CLU11) pressed at 0.1 s, ACC (SCC12 ACCMode) on from 0.15 s, within
  the panda's 8 samples after a button interaction (hyundai_common_cruise_state_check)."""
  v = dict(HYUNDAI_VALUES)
  v["CLU11"] = {"CF_Clu_CruiseSwMain": 1 if 10 <= frame < 20 else 0}
  v["SCC12"] = {"ACCMode": 1 if frame >= 15 else 0}
  return v


def toyota_values(frame):
  """The Toyota driver engages cruise at 0.5 s, once every message the panda checks has
  arrived: the panda's lag check (safety_tick) clears controls_allowed for a message not yet
  received, and only a new rising edge of CRUISE_ACTIVE allows controls again, so an
  engagement before the plant's slowest frame (EPS_STATUS, 25 Hz) would be lost."""
  v = dict(TOYOTA_VALUES)
  v["PCM_CRUISE"] = dict(v["PCM_CRUISE"], CRUISE_ACTIVE=1 if frame >= 50 else 0)
  return v


def rest_of_car(CI, packers, bus_of, frame):
  out = []
  values = toyota_values(frame) if PROFILE == "toyota_tss2" else hyundai_values(frame)
  names = set()
  for bus, cp in CI.can_parsers.items():
    if cp is None:
      continue
    for a, st in cp.message_states.items():
      if a in EPS_FRAMES and cp.bus == 0:
        continue
      names.add((st.name, cp.bus))
      out.append(packers[bus].make_can_msg(st.name, cp.bus, values.get(st.name, {})))
  if PROFILE == "hyundai_classic":
    pt = next(bus for bus, cp in CI.can_parsers.items() if cp is not None and cp.bus == 0)
    out += [packers[pt].make_can_msg(n, 0, values.get(n, {})) for n in HYUNDAI_PANDA_RX if (n, 0) not in names]
    out = [(a, hyundai_seal(a, d, frame), b) if b == 0 else (a, d, b) for a, d, b in out]
  return out


def main():
  ffi, safety = load_safety()
  CP = CarInterface.get_params(CANDIDATE, gen_empty_fingerprint(), [], False, False, False)
  CI = CarInterface(CP)
  sc = CP.safetyConfigs[0]
  assert safety.set_safety_hooks(sc.safetyModel.raw, sc.safetyParam) == 0, "safety mode"
  packers = {bus: CANPacker(cp.dbc_name) for bus, cp in CI.can_parsers.items() if cp is not None}

  sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
  sock.bind(addr(ECU))
  sock.setblocking(False)
  plant = addr(PLANT)

  # The run starts at the plant's first frame (bounded wait: the plant may still be starting).
  deadline = time.monotonic() + 20.0
  while True:
    try:
      sock.recv(64)
      break
    except BlockingIOError:
      if time.monotonic() > deadline:
        sys.exit(f"no frame from the plant at {PLANT} within 20 s")
      time.sleep(0.005)
  t0 = time.monotonic()
  frame = 0
  counter = 0
  rx = {"eps": 0, "rx_rejected_by_safety": 0}
  angle_err_max = 0.0
  angle_samples = 0
  offset_max = 0.0
  blocked_while = {}
  swa = None          # plant SWA of the tick that sent the newest EPS frames
  last_ss = None
  tx_allowed = tx_blocked = 0
  pressed_seen = pressed_wrong = 0
  fault_seen_at = None
  fault_injected_at = None
  fault_cleared = False
  step_sent = None
  eps_latency = None
  swa_latency = None
  swa_at_step = None
  swa_min = swa_max = 0.0
  rx_fail = None
  safety_valid_ticks = safety_ticks = 0
  eps_torque_max = 0.0
  log = []
  next_t = t0
  while True:
    now = time.monotonic()
    t = now - t0
    if t > DURATION:
      break
    # ---- the plant's frames since the last control step
    batch = []
    while True:
      try:
        w = sock.recv(64)
      except BlockingIOError:
        break
      a, d = unwire(w)
      tr = time.monotonic()
      if a == STEERING_STATE:
        last_ss = struct.unpack_from("<h", d, 2)[0] * 0.05
        continue
      if a not in EPS_FRAMES:
        continue
      rx["eps"] += 1
      if a == ANGLE_FRAME:
        swa = last_ss
      batch.append((a, d, 0))
      safety.set_timer(int(tr * 1e6) & 0xFFFFFFFF)
      if not safety.safety_rx_hook(packet(ffi, a, d)):
        rx["rx_rejected_by_safety"] += 1
      if step_sent is not None and eps_latency is None and a == TORQUE_FRAME:
        if PROFILE == "toyota_tss2":
          eps_tq = struct.unpack_from(">h", d, 5)[0]
        else:
          eps_tq = ((d[6] >> 4) | (d[7] << 4)) - 2048
        if eps_tq != 0:
          eps_latency = tr - step_sent
    now_ns = int(time.monotonic() * 1e9)
    others = rest_of_car(CI, packers, None, frame)
    for a, d, b in others:
      safety.set_timer(int(time.monotonic() * 1e6) & 0xFFFFFFFF)
      safety.safety_rx_hook(packet(ffi, a, d, b))
    safety.set_timer(int(time.monotonic() * 1e6) & 0xFFFFFFFF)
    safety.tick()
    if t > 1.0:
      safety_ticks += 1
      why = safety.rx_checks_failure()
      if why == 0:
        safety_valid_ticks += 1
      elif rx_fail is None:
        rx_fail = (hex(safety.rx_check_addr(why >> 8)), why & 0xFF, round(t, 3))
    CS = CI.update([(now_ns, batch + others)])

    # ---- what the plant's frames say against the plant's own SWA
    if swa is not None and t > 0.5 and batch and (PROFILE != "toyota_tss2" or CS.steeringAngleOffsetDeg != 0.0 or CI.CS.angle_offset.initialized):
      # Toyota: CarState's angle is the precise torque-sensor angle minus a learned offset
      err = abs(CS.steeringAngleDeg + CS.steeringAngleOffsetDeg - swa)
      offset_max = max(offset_max, abs(CS.steeringAngleOffsetDeg))
      angle_err_max = max(angle_err_max, err)
      angle_samples += 1
    if last_ss is not None:
      swa_min, swa_max = min(swa_min, last_ss), max(swa_max, last_ss)

    # ---- the scenario: torque steps, a driver pulse, an injected fault, recovery
    driver_nm = 2.0 if 4.0 <= t < 5.0 else 0.0
    lat = 1.0 <= t < 6.5
    torque = 0.0
    if 1.0 <= t < 2.5:
      torque = 1.0
    elif 2.5 <= t < 4.0:
      torque = -1.0
    elif 5.0 <= t < 6.5:
      torque = 0.3
    expect_pressed = abs(driver_nm / DRIVER_NM_PER_UNIT) > STEER_THRESHOLD
    if t > 0.5 and (4.1 <= t < 5.0 or t < 3.9):
      if CS.steeringPressed:
        pressed_seen += 1 if expect_pressed else 0
        pressed_wrong += 0 if expect_pressed else 1
      elif expect_pressed:
        pressed_wrong += 1

    CC = structs.CarControl()
    CC.enabled = lat
    CC.latActive = lat
    CC.actuators.torque = torque
    _, sends = CI.apply(CC.as_reader(), now_ns)
    for a, d, b in sends:
      if a != REQUEST or b != 0:
        continue
      safety.set_timer(int(time.monotonic() * 1e6) & 0xFFFFFFFF)
      if safety.safety_tx_hook(packet(ffi, a, d)):
        tx_allowed += 1
      else:
        tx_blocked += 1
        k = f"lat={int(lat)} allowed={int(safety.get_controls_allowed())}"
        blocked_while[k] = blocked_while.get(k, 0) + 1
      d = bytearray(d)
      if fault_injected_at is None and t >= 5.5:
        d[-1 if PROFILE == "toyota_tss2" else 6] ^= 0x5A  # the checksum byte
        fault_injected_at = t
      sock.sendto(wire(a, d), plant)
      if step_sent is None and t >= 1.0:
        step_sent = time.monotonic()
        swa_at_step = last_ss
    if step_sent is not None and swa_latency is None and last_ss is not None and swa_at_step is not None:
      if abs(last_ss - swa_at_step) >= 0.5:
        swa_latency = time.monotonic() - step_sent
    if fault_injected_at is not None and CS.steerFaultTemporary and fault_seen_at is None:
      fault_seen_at = t
    if fault_seen_at is not None and t > fault_seen_at + 2.0 and not CS.steerFaultTemporary:
      fault_cleared = True
    eps_torque_max = max(eps_torque_max, abs(CS.steeringTorqueEps))
    # ---- the simulator: driver torque (the plant's own dialect) every control step
    for _ in range(1):
      a, d = driver_torque_frame(counter, driver_nm)
      counter += 1
      sock.sendto(wire(a, d), plant)
    if frame % 10 == 0:
      log.append([round(t, 2), last_ss, round(CS.steeringAngleDeg, 3), CS.steeringPressed,
                  CS.steerFaultTemporary, round(CS.steeringTorqueEps, 1)])
    frame += 1
    next_t += DT
    time.sleep(max(0.0, next_t - time.monotonic()))

  states = CI.can_parsers[list(CI.can_parsers)[0]].message_states
  invalid = [st.name for cp in CI.can_parsers.values() if cp is not None for st in cp.message_states.values()
             if not st.valid(cp._last_update_nanos, False)]
  eps_valid = {hex(a): bool(states[a].timestamps) and states[a].counter_fail < 5 for a in EPS_FRAMES if a in states}
  report = {
    "profile": PROFILE, "candidate": str(CANDIDATE), "frames": frame, "eps_frames": rx["eps"],
    "rx_rejected_by_safety": rx["rx_rejected_by_safety"], "tx_allowed": tx_allowed, "tx_blocked": tx_blocked,
    "safety_valid_fraction": safety_valid_ticks / max(1, safety_ticks), "safety_first_failure": rx_fail,
    "angle_err_max_deg": angle_err_max, "angle_offset_max_deg": offset_max, "can_valid": bool(CS.canValid), "invalid_messages": invalid,
    "tx_blocked_while": blocked_while, "angle_samples": angle_samples, "angle_lsb_deg": ANGLE_LSB,
    "swa_min_deg": swa_min, "swa_max_deg": swa_max,
    "pressed_seen": pressed_seen, "pressed_wrong": pressed_wrong,
    "fault_injected_at": fault_injected_at, "fault_seen_at": fault_seen_at, "fault_cleared": fault_cleared,
    "request_to_eps_frame_s": eps_latency, "request_to_swa_0p5deg_s": swa_latency,
    "eps_torque_max": eps_torque_max, "parser_valid": eps_valid, "log": log,
  }
  with open(REPORT, "w") as f:
    json.dump(report, f, indent=1)


if __name__ == "__main__":
  main()
