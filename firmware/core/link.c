/* balbot host link over the generated protocol codec (see link.h). */
#include "link.h"
#include "param_store.h"

#include <string.h>

#include "balbot_config.h"
#include "balbot_proto.h"
#include "balbot_telemetry.h"
#include "hal.h"

/* The core's numbers are the protocol's: fail the build, not the robot, if they drift. */
#ifdef __cplusplus
#define BALBOT_STATIC_ASSERT(cond, msg) static_assert(cond, msg)
#else
#define BALBOT_STATIC_ASSERT(cond, msg) _Static_assert(cond, msg)
#endif
BALBOT_STATIC_ASSERT(BALBOT_FAULT_TILT == BALBOT_PROTO_FAULT_TILT, "fault bits");
BALBOT_STATIC_ASSERT(BALBOT_FAULT_HOST_TIMEOUT == BALBOT_PROTO_FAULT_HOST_TIMEOUT, "fault bits");
BALBOT_STATIC_ASSERT(BALBOT_FAULT_MOTOR_MISSING == BALBOT_PROTO_FAULT_MOTOR_MISSING, "fault bits");
BALBOT_STATIC_ASSERT(BALBOT_FAULT_MOTOR_ERROR == BALBOT_PROTO_FAULT_MOTOR_ERROR, "fault bits");
BALBOT_STATIC_ASSERT(BALBOT_FAULT_IMU == BALBOT_PROTO_FAULT_IMU, "fault bits");
BALBOT_STATIC_ASSERT(BALBOT_FAULT_LOW_BATTERY == BALBOT_PROTO_FAULT_LOW_BATTERY, "fault bits");
BALBOT_STATIC_ASSERT(BALBOT_FAULT_OVERRUN == BALBOT_PROTO_FAULT_OVERRUN, "fault bits");
BALBOT_STATIC_ASSERT(BALBOT_FAULT_TRACK_STARVED == BALBOT_PROTO_FAULT_TRACK_STARVED, "fault bits");
BALBOT_STATIC_ASSERT(BALBOT_FAULT_SERVO_SETUP == BALBOT_PROTO_FAULT_SERVO_SETUP, "fault bits");
BALBOT_STATIC_ASSERT(BALBOT_MODE_ONBOARD == BALBOT_PROTO_MODE_ONBOARD &&
                   BALBOT_MODE_TRACK == BALBOT_PROTO_MODE_TRACK &&
                   BALBOT_MODE_TELEOP == BALBOT_PROTO_MODE_TELEOP &&
                   BALBOT_MODE_BALANCE == BALBOT_PROTO_MODE_BALANCE &&
                   BALBOT_MODE_IDLE == BALBOT_PROTO_MODE_IDLE,
               "modes");
BALBOT_STATIC_ASSERT(BALBOT_CTRL_LQR == BALBOT_PROTO_CONTROLLER_LQR &&
                     BALBOT_CTRL_FBFN == BALBOT_PROTO_CONTROLLER_FBFN, "controllers");
BALBOT_STATIC_ASSERT(BALBOT_PARAM_COUNT <= 0xFFFF, "param ids are u16");
/* send_telemetry fills these 13 telemetry fields itself (t_us, t_ms, mode, faults,
 * wheel_goal_l/r, loop_time_us, overruns, rx_dropped, crc_errors, tx_skipped, battery_mv,
 * setpoint_age_ms); every other field is a TELEMETRY value (balbot_telemetry_to_msg). */
BALBOT_STATIC_ASSERT(BALBOT_TELEMETRY_MSG_LINK_FIELDS == 13u,
                     "a telemetry field is neither a TELEMETRY value nor filled here");

#define RX_BYTES_PER_POLL 64u /* bounds the time one poll spends parsing */

static struct {
  balbot_parser_t parser;
  balbot_link_stats_t stats;
  uint8_t seq;
  unsigned replies_this_period;
  uint32_t telem_phase;  /* telemetry_rate_hz accumulated per control step */
  bool listing;          /* param_list in progress */
  uint16_t list_next;
} L;

void balbot_link_init(void) {
  memset(&L, 0, sizeof L);
  balbot_parser_init(&L.parser);
}

const balbot_link_stats_t *balbot_link_stats(void) { return &L.stats; }

static uint16_t sat16(uint64_t v) { return v > 0xFFFFu ? 0xFFFFu : (uint16_t)v; }

/* The protocol's char[N]: NUL-padded, not terminated when full. */
static void put_chars(char *dst, size_t n, const char *src) {
  size_t i = 0;
  for (; i < n && src[i] != '\0'; ++i) dst[i] = src[i];
  for (; i < n; ++i) dst[i] = '\0';
}

/* One whole frame or nothing: a partial frame would corrupt the next one too. */
static bool send(const uint8_t *frame, size_t len) {
  if (len == 0 || hal_serial_write(frame, len) != len) { /* all or nothing (hal.h) */
    L.stats.tx_skipped++;
    return false;
  }
  L.stats.tx_frames++;
  L.seq++;
  return true;
}

static bool reply_budget(void) {
  if (L.replies_this_period >= BALBOT_PROTO_TX_FRAMES_PER_PERIOD) {
    L.stats.tx_skipped++;
    return false;
  }
  L.replies_this_period++;
  return true;
}

static void send_ack(const balbot_frame_t *f) {
  if (!reply_budget()) return;
  const balbot_msg_ack_t m = {f->msg_id, f->seq};
  uint8_t buf[BALBOT_MSG_ACK_FRAME_MAX];
  send(buf, balbot_msg_ack_encode(buf, sizeof buf, L.seq, &m));
}

static void send_nack(const balbot_frame_t *f, uint8_t code, const char *reason) {
  if (!reply_budget()) return;
  balbot_msg_nack_t m;
  memset(&m, 0, sizeof m);
  m.msg_id = f->msg_id;
  m.seq = f->seq;
  m.code = code;
  put_chars(m.reason, sizeof m.reason, reason);
  uint8_t buf[BALBOT_MSG_NACK_FRAME_MAX];
  send(buf, balbot_msg_nack_encode(buf, sizeof buf, L.seq, &m));
}

static bool send_param(uint16_t id) {
  float value = 0.0f;
  if (!balbot_param_get(id, &value)) return false;
  balbot_msg_param_value_t m;
  memset(&m, 0, sizeof m);
  m.id = id;
  m.count = (uint16_t)BALBOT_PARAM_COUNT;
  m.value = value;
  m.min = balbot_param_defs[id].min;
  m.max = balbot_param_defs[id].max;
  put_chars(m.name, sizeof m.name, balbot_param_defs[id].name);
  uint8_t buf[BALBOT_MSG_PARAM_VALUE_FRAME_MAX];
  return send(buf, balbot_msg_param_value_encode(buf, sizeof buf, L.seq, &m));
}

static void send_hello_reply(void) {
  if (!reply_budget()) return;
  const balbot_status_t *st = balbot_status();
  balbot_msg_hello_reply_t m;
  memset(&m, 0, sizeof m);
  m.protocol_version = BALBOT_PROTO_VERSION;
  m.spec_hash = BALBOT_PROTO_SPEC_HASH;
  memcpy(m.robot_digest, BALBOT_ROBOT_DIGEST, sizeof m.robot_digest); /* 16 hex digits */
  put_chars(m.firmware_version, sizeof m.firmware_version, BALBOT_FIRMWARE_VERSION);
  m.control_rate_hz = BALBOT_CONTROL_RATE_HZ;
  m.param_count = (uint16_t)BALBOT_PARAM_COUNT;
  m.mode = st->mode;
  m.faults = (uint16_t)st->faults;
  const balbot_servo_setup_t *su = balbot_servo_setup();
  m.servo_setup = su->state;
  m.servo_setup_id = su->id;
  m.servo_reboots = su->reboots;
  uint8_t buf[BALBOT_MSG_HELLO_REPLY_FRAME_MAX];
  send(buf, balbot_msg_hello_reply_encode(buf, sizeof buf, L.seq, &m));
}

static void send_param_store(void) {
  if (!reply_budget()) return;
  const balbot_param_store_t *s = balbot_param_store();
  balbot_msg_param_store_t m;
  memset(&m, 0, sizeof m);
  m.source = s->source;
  m.state = s->state;
  m.modified = s->modified ? 1u : 0u;
  m.layout_version = BALBOT_PARAM_STORE_LAYOUT;
  m.count = (uint16_t)BALBOT_PARAM_COUNT;
  m.bytes = s->bytes;
  uint8_t buf[BALBOT_MSG_PARAM_STORE_FRAME_MAX];
  send(buf, balbot_msg_param_store_encode(buf, sizeof buf, L.seq, &m));
}

/* Robot time of a traj_point: its u32 ms stamp, unwrapped around the current time. */
static uint64_t unwrap_ms(uint32_t t_ms) {
  const uint64_t now = hal_time_us();
  const int64_t ahead_ms = (int32_t)(t_ms - (uint32_t)(now / 1000u));
  const int64_t t = (int64_t)(now / 1000u) + ahead_ms;
  return t < 0 ? 0u : (uint64_t)t * 1000u;
}

static void dispatch(const balbot_frame_t *f) {
  switch (f->msg_id) {
    case BALBOT_MSG_HELLO_ID:
      balbot_heartbeat();
      send_hello_reply();
      break;
    case BALBOT_MSG_HEARTBEAT_ID:
      balbot_heartbeat();
      break;
    case BALBOT_MSG_SETPOINT_ID: { /* streamed: no ack, only a nack when refused */
      balbot_msg_setpoint_t m;
      if (balbot_msg_setpoint_decode(f, &m) && !balbot_set_setpoint(m.v, m.w, m.knee_height))
        send_nack(f, BALBOT_PROTO_NACK_CODE_OUT_OF_RANGE, "setpoint not finite");
      break;
    }
    case BALBOT_MSG_TRAJ_POINT_ID: {
      balbot_msg_traj_point_t m;
      if (!balbot_msg_traj_point_decode(f, &m)) break;
      const float q[3] = {m.x, m.y, m.theta}, mu[2] = {m.v, m.w};
      if (!balbot_push_reference(unwrap_ms(m.t_ms), q, mu))
        send_nack(f, BALBOT_PROTO_NACK_CODE_OUT_OF_RANGE, "point not finite");
      break;
    }
    case BALBOT_MSG_MODE_ID: {
      balbot_msg_mode_t m;
      if (!balbot_msg_mode_decode(f, &m)) break;
      if (m.mode >= BALBOT_PROTO_MODE_COUNT || m.controller >= BALBOT_PROTO_CONTROLLER_COUNT) {
        send_nack(f, BALBOT_PROTO_NACK_CODE_BAD_MODE, "no such mode/controller");
      } else if (!balbot_set_mode((balbot_mode_t)m.mode)) {
        send_nack(f, BALBOT_PROTO_NACK_CODE_REFUSED, balbot_mode_refusal());
      } else {
        (void)balbot_set_controller((balbot_controller_t)m.controller);
        send_ack(f);
      }
      break;
    }
    case BALBOT_MSG_PARAM_GET_ID: {
      balbot_msg_param_get_t m;
      if (!balbot_msg_param_get_decode(f, &m)) break;
      if (m.id >= BALBOT_PARAM_COUNT) send_nack(f, BALBOT_PROTO_NACK_CODE_UNKNOWN_PARAM, "no such id");
      else if (reply_budget()) send_param(m.id);
      break;
    }
    case BALBOT_MSG_PARAM_SET_ID: {
      balbot_msg_param_set_t m;
      if (!balbot_msg_param_set_decode(f, &m)) break;
      const char *why = balbot_param_refusal(m.id, m.value);
      if (m.id >= BALBOT_PARAM_COUNT) {
        send_nack(f, BALBOT_PROTO_NACK_CODE_UNKNOWN_PARAM, "no such id");
      } else if (why != NULL || !balbot_param_set(m.id, m.value)) {
        /* the reason (char[32]) is what the host shows: e.g. the r2/r1 stability limit */
        send_nack(f, BALBOT_PROTO_NACK_CODE_OUT_OF_RANGE, why != NULL ? why : "refused");
      } else {
        send_ack(f);
        if (reply_budget()) send_param(m.id);
      }
      break;
    }
    case BALBOT_MSG_PARAM_LIST_ID: {
      balbot_msg_param_list_t m;
      if (!balbot_msg_param_list_decode(f, &m)) break;
      L.listing = m.start < BALBOT_PARAM_COUNT;
      L.list_next = m.start;
      if (!L.listing) send_nack(f, BALBOT_PROTO_NACK_CODE_UNKNOWN_PARAM, "start beyond count");
      break;
    }
    case BALBOT_MSG_PARAM_COMMIT_ID: { /* EEPROM writes may block: never while driving */
      balbot_msg_param_commit_t m;
      if (!balbot_msg_param_commit_decode(f, &m)) break;
      if (m.confirm != BALBOT_PROTO_PARAM_COMMIT_CONFIRM) {
        send_nack(f, BALBOT_PROTO_NACK_CODE_REFUSED, "confirm word wrong");
      } else if (balbot_status()->mode != BALBOT_MODE_IDLE) {
        send_nack(f, BALBOT_PROTO_NACK_CODE_REFUSED, "commit only in mode idle");
      } else if (!balbot_param_store_commit()) {
        send_nack(f, BALBOT_PROTO_NACK_CODE_REFUSED, "EEPROM write failed");
      } else {
        send_ack(f);
      }
      send_param_store();
      break;
    }
    case BALBOT_MSG_PARAM_RESET_ID: {
      balbot_msg_param_reset_t m;
      if (!balbot_msg_param_reset_decode(f, &m)) break;
      if (m.commit && balbot_status()->mode != BALBOT_MODE_IDLE) {
        send_nack(f, BALBOT_PROTO_NACK_CODE_REFUSED, "commit only in mode idle");
      } else if (!balbot_param_store_reset(m.commit != 0)) {
        send_nack(f, BALBOT_PROTO_NACK_CODE_REFUSED, "EEPROM write failed");
      } else {
        send_ack(f);
      }
      send_param_store();
      break;
    }
    case BALBOT_MSG_PARAM_STORE_GET_ID:
      send_param_store();
      break;
    default: /* a robot-to-host message, or one this firmware does not handle */
      send_nack(f, BALBOT_PROTO_NACK_CODE_UNKNOWN_MESSAGE, "not handled");
      break;
  }
}

void balbot_link_poll(void) {
  uint8_t buf[RX_BYTES_PER_POLL];
  const size_t n = hal_serial_read(buf, sizeof buf);
  for (size_t i = 0; i < n; ++i) {
    const balbot_frame_t *f = balbot_parser_feed(&L.parser, buf[i]);
    if (f) {
      L.stats.rx_frames++;
      dispatch(f);
    }
  }
  L.stats.rx_dropped = balbot_parser_dropped(&L.parser);
  L.stats.crc_errors = L.parser.crc_errors;
}

static void send_telemetry(const balbot_status_t *st) {
  balbot_msg_telemetry_t m;
  memset(&m, 0, sizeof m);
  const uint64_t now = st->t_us;
  m.t_us = (uint32_t)now;
  m.t_ms = (uint32_t)(now / 1000u); /* what traj_point.t_ms refers to, whatever the uptime */
  m.mode = st->mode;
  m.faults = (uint16_t)st->faults;
  balbot_telemetry_to_msg(&m, st); /* the TELEMETRY values (generated) */
  m.wheel_goal_l = st->wheel_goal[0];
  m.wheel_goal_r = st->wheel_goal[1];
  m.loop_time_us = sat16(st->loop_time_us);
  m.overruns = sat16(st->overruns);
  m.rx_dropped = sat16(L.stats.rx_dropped);
  m.crc_errors = sat16(L.stats.crc_errors);
  m.tx_skipped = sat16(L.stats.tx_skipped);
  m.battery_mv = st->battery_v > 0.0f && st->battery_v < 65.0f
                     ? (uint16_t)(st->battery_v * 1000.0f) : 0u;
  m.setpoint_age_ms = now > st->last_host_us ? sat16((now - st->last_host_us) / 1000u) : 0u;
  uint8_t buf[BALBOT_MSG_TELEMETRY_FRAME_MAX];
  send(buf, balbot_msg_telemetry_encode(buf, sizeof buf, L.seq, &m));
}

void balbot_link_step(const balbot_status_t *st) {
  L.replies_this_period = 0;
  float rate = 0.0f;
  (void)balbot_param_get(BALBOT_P_TELEMETRY_RATE_HZ, &rate);
  /* Bresenham-style pacing: exactly telemetry_rate_hz frames per second on average. */
  L.telem_phase += (uint32_t)rate;
  if (L.telem_phase >= BALBOT_CONTROL_RATE_HZ) {
    L.telem_phase %= BALBOT_CONTROL_RATE_HZ;
    send_telemetry(st);
  }
  while (L.listing && L.replies_this_period < BALBOT_PROTO_TX_FRAMES_PER_PERIOD) {
    L.replies_this_period++;
    if (!send_param(L.list_next)) break; /* no room: same id next period */
    if (++L.list_next >= BALBOT_PARAM_COUNT) L.listing = false;
  }
}
