/* cohesive serial link, version 2: COBS framing, CRC-16/CCITT-FALSE and every frame type of
 * docs/serial-protocol.md. Pure C99: bytes in, structs out; no heap, no I/O, reentrant. */
#ifndef COHESIVE_LINK_H
#define COHESIVE_LINK_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define CL_LINK_VERSION 2u
#define CL_MAX_FRAME 256u   /* longest decoded frame a receiver accepts [bytes] (F3) */
#define CL_MAX_ENCODED 258u /* longest COBS run of a CL_MAX_FRAME frame [bytes] */
#define CL_ERROR_TEXT 200u  /* most bytes of an Error's text */
#define CL_WIRE_MAX 260u    /* room for any frame this side sends, delimiter included */

enum cl_type {
    CL_HELLO = 0x01,
    CL_CAPABILITIES = 0x02,
    CL_SENSOR_REPORT = 0x10,
    CL_VELOCITY = 0x20,
    CL_STOP = 0x21,
    CL_HEARTBEAT = 0x30,
    CL_ERROR = 0x7F
};

/* Why a frame was rejected (F2, F3); CL_OK for a frame that decoded. */
enum cl_status {
    CL_OK = 0,
    CL_BAD_COBS,
    CL_BAD_SIZE,    /* shorter than header and CRC, or longer than CL_MAX_FRAME */
    CL_BAD_CRC,
    CL_BAD_VERSION, /* an intact frame of another link version */
    CL_BAD_TYPE,
    CL_BAD_LENGTH   /* a payload length other than its type's */
};

enum cl_status_bit {
    CL_ST_MOTORS_ENABLED = 1u << 0,
    CL_ST_ESTOP_LATCHED = 1u << 1,
    CL_ST_WATCHDOG_TRIPPED = 1u << 2, /* not armed */
    CL_ST_SPEED_LIMITED = 1u << 3,
    CL_ST_SENSOR_FAULT = 1u << 4,
    CL_ST_NO_HELLO = 1u << 5,
    CL_ST_FORCE_SATURATED = 1u << 6
};

enum cl_error_code {
    CL_E_BAD_FRAME = 1,
    CL_E_UNSUPPORTED_VERSION = 2,
    CL_E_MOTOR_FAULT = 3,
    CL_E_SENSOR_FAULT = 4,
    CL_E_COMMAND_REFUSED = 5
};

typedef struct {
    uint8_t version;       /* link version the host speaks */
    uint32_t dt_us;        /* the host's update period [us] */
    uint16_t heartbeat_ms; /* the host sends something at least this often [ms] */
} cl_hello;

typedef struct {
    uint8_t version;
    uint8_t axes;              /* bit 0 x, bit 1 y, bit 2 z */
    uint16_t watchdog_ms;      /* [ms] */
    uint32_t report_period_us; /* [us] */
    uint16_t loop_rate_hz;     /* [Hz] */
    float max_speed;           /* [m/s] */
    float encoder_resolution;  /* [m per count] */
    float force_range;         /* [force unit] */
    uint8_t force_unit;        /* 0 newton, 1 the sensor's raw unit */
    int8_t force_sign;         /* +1, -1, 0 unknown */
    uint32_t boot_id;          /* non-zero, new at each power-up */
} cl_capabilities;

typedef struct {
    uint32_t mcu_time_us; /* when the encoder was read [us, wraps] */
    float position[3];    /* [m] since power-up */
    float force[3];       /* mean over the window [force unit] */
    uint16_t status;      /* cl_status_bit */
} cl_sensor_report;

typedef struct {
    float velocity[3];    /* [m/s] */
    uint32_t duration_us; /* [us] */
} cl_velocity;

typedef struct {
    uint8_t code;
    uint8_t text_len;     /* 0 ... CL_ERROR_TEXT */
    const uint8_t *text;  /* UTF-8; a decoded frame's points into the buffer it was decoded in */
} cl_error;

typedef struct {
    uint8_t type; /* cl_type */
    uint16_t seq;
    union {
        cl_hello hello;
        cl_capabilities capabilities;
        cl_sensor_report report;
        cl_velocity velocity;
        uint8_t stop_mode; /* 0 hold, anything else an emergency stop */
        uint32_t heartbeat_time_us;
        cl_error error;
    } u;
} cl_frame;

/* CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final xor). */
uint16_t cl_crc16(const uint8_t *data, size_t len);

/* COBS-encode len bytes into out (room for len + len/254 + 1); returns the encoded length.
 * In place when in is out + 1 and len is under 254, as for every frame of the link. */
size_t cl_cobs_encode(const uint8_t *in, size_t len, uint8_t *out);

/* COBS-decode one frame (no delimiter) into out of cap bytes, which may be in itself; returns
 * the decoded length, or -1 for a bad encoding or a result longer than cap. */
int cl_cobs_decode(const uint8_t *in, size_t len, uint8_t *out, size_t cap);

/* Encode frame f with f->seq and header version into out (cl_wire_bound(f) bytes, at most
 * CL_WIRE_MAX), delimiter included; returns the bytes written, 0 for an unknown type or an
 * overlong error text. */
size_t cl_encode(const cl_frame *f, uint8_t version, uint8_t *out);

/* The most bytes cl_encode writes for f (delimiter included), 0 for a type it cannot encode. */
size_t cl_wire_bound(const cl_frame *f);

/* COBS-decode one frame without its delimiter in place and check its size and CRC: the
 * decoded length (header, payload and CRC) now at the start of buf, or minus a cl_status. */
int cl_unframe(uint8_t *buf, size_t len);

/* The fields of an unframed frame of n bytes (F2): its version, type and payload length. */
enum cl_status cl_parse(const uint8_t *raw, size_t n, cl_frame *f);

/* cl_unframe then cl_parse: decodes buf in place (an Error's text points into it). */
enum cl_status cl_decode(uint8_t *buf, size_t len, cl_frame *f);

/* The version a Hello asks for (H3), from an unframed frame of n bytes: one of type 0x01 with
 * a payload, whatever its header version and length; -1 for anything else. */
int cl_asked_version(const uint8_t *raw, size_t n);

/* Cuts a byte stream into frames at each delimiter (F1, F3): a run longer than
 * CL_MAX_ENCODED without a delimiter is dropped up to the next one and counted once. */
typedef struct {
    uint8_t buf[CL_MAX_ENCODED];
    uint16_t len;
    uint8_t overflowed;
    uint8_t ready; /* buf holds a frame handed out by the last push */
} cl_splitter;

enum cl_split {
    CL_SPLIT_NONE = 0, /* byte kept, no frame yet */
    CL_SPLIT_FRAME,    /* buf[0 .. len) holds a frame; the next call starts a new one */
    CL_SPLIT_OVERFLOW  /* an overlong run began: count one bad frame */
};

void cl_splitter_init(cl_splitter *s);
enum cl_split cl_splitter_push(cl_splitter *s, uint8_t byte);

#ifdef __cplusplus
}
#endif

#endif
