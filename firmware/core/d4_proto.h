/* delta4 host <-> MCU wire protocol: the constants of docs/protocol.md.
 *
 * Written from the spec; tests/test_firmware.py checks every value below against the Python
 * reference implementation (delta4_env/backends/serial/protocol.py), so the two cannot drift apart.
 */
#ifndef D4_PROTO_H
#define D4_PROTO_H

#include <stdint.h>

#define D4_PROTOCOL_VERSION 4u
#define D4_SCHEMA_HASH 0xBB21D6E1u

#define D4_SYNC0 0xA5u
#define D4_SYNC1 0x5Au
#define D4_HEADER_SIZE 6u   /* SYNC0 SYNC1 LEN TYPE SEQ(u16) */
#define D4_OVERHEAD 10u     /* header + CRC32 */
#define D4_MAX_PAYLOAD 128u
#define D4_MAX_FRAME (D4_MAX_PAYLOAD + D4_OVERHEAD)
#define D4_N_JOINTS 4u

/* message types: host -> MCU below 0x80, MCU -> host from 0x80 */
#define D4_MSG_HELLO 0x01u
#define D4_MSG_ENABLE 0x02u
#define D4_MSG_DISABLE 0x03u
#define D4_MSG_TORQUE 0x04u
#define D4_MSG_HEARTBEAT 0x05u
#define D4_MSG_ESTOP 0x06u
#define D4_MSG_ESTOP_CLEAR 0x07u
#define D4_MSG_LAW 0x08u
#define D4_MSG_REFERENCE 0x09u
#define D4_MSG_RESIDUAL 0x0Au
#define D4_MSG_RUN 0x0Bu
#define D4_MSG_HELLO_ACK 0x81u
#define D4_MSG_STATE 0x82u
#define D4_MSG_REPORT 0x83u

/* payload sizes (bytes), fixed per type */
#define D4_LEN_HELLO 10u
#define D4_LEN_ENABLE 16u
#define D4_LEN_DISABLE 0u
#define D4_LEN_TORQUE 16u
#define D4_LEN_HEARTBEAT 0u
#define D4_LEN_ESTOP 1u
#define D4_LEN_ESTOP_CLEAR 0u
#define D4_LEN_LAW 77u
#define D4_LEN_REFERENCE 52u
#define D4_LEN_RESIDUAL 16u
#define D4_LEN_RUN 5u
#define D4_LEN_HELLO_ACK 106u
#define D4_LEN_STATE 64u
#define D4_LEN_REPORT 67u

/* MCU states */
#define D4_STATE_IDLE 0u
#define D4_STATE_DISABLED 1u
#define D4_STATE_ENABLED 2u
#define D4_STATE_FAULT 3u
#define D4_STATE_ESTOP 4u

/* reply codes */
#define D4_REPLY_OK 0u
#define D4_REPLY_REFUSED_STATE 1u
#define D4_REPLY_REFUSED_FAULT 2u
#define D4_REPLY_BAD_VALUE 3u
#define D4_REPLY_STALE_SEQ 4u
#define D4_REPLY_VERSION_MISMATCH 5u
#define D4_REPLY_SCHEMA_MISMATCH 6u
#define D4_REPLY_PERIOD_MISMATCH 7u
#define D4_REPLY_ESTOP_ACTIVE 8u
#define D4_REPLY_NOT_READY 9u
#define D4_REPLY_EVENT 0xFFu

/* fault_flags bits */
#define D4_FAULT_WATCHDOG (1u << 0)
#define D4_FAULT_ESTOP_HOST (1u << 1)
#define D4_FAULT_ESTOP_BUTTON (1u << 2)
#define D4_FAULT_BAD_COMMAND (1u << 3)
#define D4_FAULT_TORQUE_CLAMPED (1u << 4) /* live */
#define D4_FAULT_JOINT_LIMIT (1u << 5)
#define D4_FAULT_OVERSPEED (1u << 6)
#define D4_FAULT_ENCODER (1u << 7)
#define D4_FAULT_DRIVE_ALARM_1 (1u << 8) /* bits 8..11: joints 1..4 */
#define D4_FAULT_PLANT (1u << 12)        /* emulator only */
#define D4_FAULT_LIMIT_RECOVERY (1u << 13) /* live */
#define D4_FAULT_BUFFER_UNDERRUN (1u << 14)
#define D4_FAULT_UNDERRUN_HOLD (1u << 15)  /* live */
#define D4_FAULT_RX_ERROR (1u << 16)       /* live */
#define D4_FAULT_REF_ERROR (1u << 17)      /* live */
#define D4_FAULT_TRACKING (1u << 18)
#define D4_FAULT_BRAKE_SLIP (1u << 19)
#define D4_FAULT_RATE_LIMITED (1u << 20)   /* live */
#define D4_FAULT_RESIDUAL_STALE (1u << 21) /* live */

/* modes (STATE, REPORT): what produces the torque output */
#define D4_MODE_OFF 0u
#define D4_MODE_HOLD 1u
#define D4_MODE_TORQUE 2u
#define D4_MODE_RUN 3u
#define D4_MODE_STOP 4u

/* brake states (STATE, REPORT) */
#define D4_BRAKE_NONE 0u
#define D4_BRAKE_ENGAGED 1u
#define D4_BRAKE_RELEASING 2u
#define D4_BRAKE_RELEASED 3u
#define D4_BRAKE_ENGAGING 4u

#define D4_DRIVE_ALARMS (0xFu << 8)
#define D4_ESTOP_FAULTS (D4_FAULT_ESTOP_HOST | D4_FAULT_ESTOP_BUTTON)
#define D4_LATCHED_FAULTS                                                                      \
    (D4_FAULT_WATCHDOG | D4_FAULT_BAD_COMMAND | D4_FAULT_JOINT_LIMIT | D4_FAULT_OVERSPEED |    \
     D4_FAULT_ENCODER | D4_DRIVE_ALARMS | D4_FAULT_PLANT | D4_FAULT_BUFFER_UNDERRUN |       \
     D4_FAULT_TRACKING | D4_FAULT_BRAKE_SLIP)

/* board inputs sampled at the tick (bitfield passed to d4_tick) */
#define D4_IN_ESTOP (1u << 0)        /* e-stop button pressed */
#define D4_IN_ALARM_1 (1u << 1)      /* bits 1..4: drive ALM outputs, joints 1..4 */
#define D4_IN_ENCODER_ERROR (1u << 5) /* an encoder read error (any joint) */

#endif
