/*
 * eha_daq.h: the eha-rig DAQ protocol, version 1, for DAQ firmware (C99, no allocation, no
 * dependence on struct packing or host byte order). The protocol is described in
 * docs/daq-protocol.md; the io station's implementation is io-process/src/protocol.rs, and
 * io-process/tests/c_header.rs checks this header against it byte for byte.
 *
 * One frame per UDP datagram, all fields little-endian, CRC-32 (IEEE 802.3, zlib's crc32) over
 * every byte before the CRC.
 *
 *   input frame, DAQ -> io station, 56 bytes      output frame, io station -> DAQ, 24 bytes
 *    0 magic   u32 "EHAI"                           0 magic   u32 "EHAO"
 *    4 version u16 1                                4 version u16 1
 *    6 kind    u16 1                                6 kind    u16 2
 *    8 seq     u32 DAQ sample counter               8 seq     u32 seq of the input it answers
 *   12 t_ns    u64 DAQ clock at the sample, ns     12 dac     i32 valve current, DAC counts
 *   20 counts  7 x i32 raw ADC counts              16 outputs u32 digital outputs
 *   48 status  u32 status bits                     20 crc     u32
 *   52 crc     u32
 */
#ifndef EHA_DAQ_H
#define EHA_DAQ_H

#include <stddef.h>
#include <stdint.h>

#define EHA_DAQ_VERSION 1u
#define EHA_INPUT_MAGIC 0x49414845u  /* "EHAI" as a little-endian u32 */
#define EHA_OUTPUT_MAGIC 0x4F414845u /* "EHAO" */
#define EHA_INPUT_KIND 1u
#define EHA_OUTPUT_KIND 2u
#define EHA_INPUT_LEN 56u
#define EHA_OUTPUT_LEN 24u
#define EHA_CHANNELS 7u

/* Channels of eha_input_frame.counts, in wire order. */
enum eha_channel {
    EHA_CH_X = 0,      /* LVDT position */
    EHA_CH_A = 1,      /* accelerometer */
    EHA_CH_P_T = 2,    /* top (rod-side) chamber pressure */
    EHA_CH_P_B = 3,    /* bottom chamber pressure */
    EHA_CH_P_S = 4,    /* supply pressure */
    EHA_CH_P_R = 5,    /* return pressure */
    EHA_CH_I_MEAS = 6  /* valve current monitor */
};

/* eha_input_frame.status */
#define EHA_STATUS_ADC_OK (1u << 0)  /* the converters ran and the counts are fresh */
#define EHA_STATUS_OVERRUN (1u << 1) /* the DAQ missed its own sample period */
#define EHA_STATUS_DUMP_ON (1u << 2) /* the dump valve is open (pressure on) */

/* eha_output_frame.outputs */
#define EHA_OUT_DUMP_ENABLE (1u << 0) /* energize the dump valve; off is the safe state */

/* Results of the decoders. */
#define EHA_OK 0
#define EHA_ERR_SHORT (-1)
#define EHA_ERR_LONG (-2)
#define EHA_ERR_MAGIC (-3)
#define EHA_ERR_VERSION (-4)
#define EHA_ERR_CRC (-5)

typedef struct {
    uint32_t seq;
    uint64_t t_ns;
    int32_t counts[EHA_CHANNELS];
    uint32_t status;
} eha_input_frame;

typedef struct {
    uint32_t seq;
    int32_t dac;
    uint32_t outputs;
} eha_output_frame;

/* CRC-32/IEEE, bitwise (small code; a firmware with cycles to spare may use a table). */
static inline uint32_t eha_crc32(const uint8_t *p, size_t n) {
    uint32_t crc = 0xFFFFFFFFu;
    size_t i;
    int k;
    for (i = 0; i < n; i++) {
        crc ^= p[i];
        for (k = 0; k < 8; k++) {
            crc = (crc >> 1) ^ (0xEDB88320u & (0u - (crc & 1u)));
        }
    }
    return ~crc;
}

static inline void eha_put_u16(uint8_t *b, uint16_t v) {
    b[0] = (uint8_t)v;
    b[1] = (uint8_t)(v >> 8);
}

static inline void eha_put_u32(uint8_t *b, uint32_t v) {
    b[0] = (uint8_t)v;
    b[1] = (uint8_t)(v >> 8);
    b[2] = (uint8_t)(v >> 16);
    b[3] = (uint8_t)(v >> 24);
}

static inline void eha_put_u64(uint8_t *b, uint64_t v) {
    eha_put_u32(b, (uint32_t)v);
    eha_put_u32(b + 4, (uint32_t)(v >> 32));
}

static inline uint16_t eha_get_u16(const uint8_t *b) {
    return (uint16_t)(b[0] | (b[1] << 8));
}

static inline uint32_t eha_get_u32(const uint8_t *b) {
    return (uint32_t)b[0] | ((uint32_t)b[1] << 8) | ((uint32_t)b[2] << 16) |
           ((uint32_t)b[3] << 24);
}

static inline uint64_t eha_get_u64(const uint8_t *b) {
    return (uint64_t)eha_get_u32(b) | ((uint64_t)eha_get_u32(b + 4) << 32);
}

/* Length, magic, version and CRC of a datagram of n bytes. */
static inline int eha_check(const uint8_t *b, size_t n, size_t len, uint32_t magic) {
    if (n < len) return EHA_ERR_SHORT;
    if (n > len) return EHA_ERR_LONG;
    if (eha_get_u32(b) != magic) return EHA_ERR_MAGIC;
    if (eha_get_u16(b + 4) != EHA_DAQ_VERSION) return EHA_ERR_VERSION;
    if (eha_get_u32(b + len - 4) != eha_crc32(b, len - 4)) return EHA_ERR_CRC;
    return EHA_OK;
}

static inline void eha_encode_input(const eha_input_frame *f, uint8_t out[EHA_INPUT_LEN]) {
    unsigned k;
    eha_put_u32(out, EHA_INPUT_MAGIC);
    eha_put_u16(out + 4, EHA_DAQ_VERSION);
    eha_put_u16(out + 6, EHA_INPUT_KIND);
    eha_put_u32(out + 8, f->seq);
    eha_put_u64(out + 12, f->t_ns);
    for (k = 0; k < EHA_CHANNELS; k++) {
        eha_put_u32(out + 20 + 4 * k, (uint32_t)f->counts[k]);
    }
    eha_put_u32(out + 48, f->status);
    eha_put_u32(out + 52, eha_crc32(out, 52));
}

static inline int eha_decode_input(const uint8_t *b, size_t n, eha_input_frame *f) {
    unsigned k;
    int rc = eha_check(b, n, EHA_INPUT_LEN, EHA_INPUT_MAGIC);
    if (rc != EHA_OK) return rc;
    f->seq = eha_get_u32(b + 8);
    f->t_ns = eha_get_u64(b + 12);
    for (k = 0; k < EHA_CHANNELS; k++) {
        f->counts[k] = (int32_t)eha_get_u32(b + 20 + 4 * k);
    }
    f->status = eha_get_u32(b + 48);
    return EHA_OK;
}

static inline void eha_encode_output(const eha_output_frame *f, uint8_t out[EHA_OUTPUT_LEN]) {
    eha_put_u32(out, EHA_OUTPUT_MAGIC);
    eha_put_u16(out + 4, EHA_DAQ_VERSION);
    eha_put_u16(out + 6, EHA_OUTPUT_KIND);
    eha_put_u32(out + 8, f->seq);
    eha_put_u32(out + 12, (uint32_t)f->dac);
    eha_put_u32(out + 16, f->outputs);
    eha_put_u32(out + 20, eha_crc32(out, 20));
}

static inline int eha_decode_output(const uint8_t *b, size_t n, eha_output_frame *f) {
    int rc = eha_check(b, n, EHA_OUTPUT_LEN, EHA_OUTPUT_MAGIC);
    if (rc != EHA_OK) return rc;
    f->seq = eha_get_u32(b + 8);
    f->dac = (int32_t)eha_get_u32(b + 12);
    f->outputs = eha_get_u32(b + 16);
    return EHA_OK;
}

#endif /* EHA_DAQ_H */
