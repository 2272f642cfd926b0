/*
 * E2E protection of the selector-bench bus, in C, for an ECU that takes the actuator emulator's
 * place: AUTOSAR E2E Profile 11, data ID mode BOTH (variant 11A). Hand-written (cantools
 * generates the signal codec, not this); it mirrors can_dbc/e2e.py exactly, and
 * tests/can_dbc/test_c_codec.py checks it against the Python code and autosar-e2e.
 *
 * Every frame is 8 bytes:
 *   byte 0           Profile 11's CRC: AUTOSAR's chained Crc_CalculateCRC8 (CRC-8 SAE J1850,
 *                    poly 0x1D) over the message's 16-bit data ID, low byte then high byte (the
 *                    data ID is never sent), then bytes 1..7; net start 0x00, no final XOR;
 *   byte 1, bits 0-3 rolling counter 0, 1, ..., 14, 0, ... (15 is invalid).
 * The data IDs per message are in the generated selector_bench_e2e_ids.h (from the DBC's
 * E2EDataID attribute).
 *
 * Use: pack a frame with the generated selector_bench_<message>_pack(), then
 * e2e_protect(frame, 8, data_id, counter) fills in counter and CRC. On reception check the
 * length (WRONG_DLC), then e2e_check() with one e2e_checker_t per message, then unpack.
 */
#ifndef SELECTOR_BENCH_E2E_H
#define SELECTOR_BENCH_E2E_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define E2E_CRC8_POLY (0x1Du)
#define E2E_CRC8_INIT (0xFFu)
#define E2E_CRC8_XOR_OUT (0xFFu)
#define E2E_FRAME_LENGTH (8u)
#define E2E_CRC_BYTE (0u)         /* CRC offset: byte 0 */
#define E2E_COUNTER_BYTE (1u)     /* counter offset: low nibble of byte 1 */
#define E2E_COUNTER_MODULUS (15u) /* counters 0..14 */
#define E2E_COUNTER_INVALID (15u)
#define E2E_P11_CRC_START (0x00u)         /* net start value of Profile 11's chained CRC calls */
#define E2E_CHECK_INITIAL_COUNTER (14u)   /* E2E_P11CheckInit: Counter = 0xE */

/* Receiver status of one frame (E2E_P11CheckStatusType); same values as can_dbc.e2e.E2EStatus. */
typedef enum {
    E2E_STATUS_OK = 0,             /* E2E_P11STATUS_OK: good CRC, counter +1 */
    E2E_STATUS_OK_SOME_LOST = 1,   /* _OKSOMELOST: good CRC, 1 < delta <= max_delta_counter */
    E2E_STATUS_REPEATED = 2,       /* _REPEATED: good CRC, same counter as the last frame */
    E2E_STATUS_WRONG_SEQUENCE = 3, /* _WRONGSEQUENCE: good CRC, counter jumped (or went back) */
    E2E_STATUS_ERROR = 4,          /* _ERROR: bad CRC / data ID, counter 15, or not 8 bytes */
    E2E_STATUS_NO_DATA = 5         /* _NONEWDATA: nothing received in a cycle (the caller says) */
} e2e_status_t;

/* Receiver state for one message (E2E_P11CheckStateType): the last counter. */
typedef struct {
    uint8_t max_delta_counter; /* the DBC's E2EMaxDeltaCounter, 1..14 */
    uint8_t last_counter;      /* E2E_CHECK_INITIAL_COUNTER after e2e_checker_init */
} e2e_checker_t;

/* Plain CRC-8 SAE J1850 of len bytes with the given start value and final XOR (E2E_CRC8_INIT /
 * E2E_CRC8_XOR_OUT: the AUTOSAR CRC library's first Crc_CalculateCRC8 call, 0x4B for
 * "123456789"). Not the E2E CRC: see e2e_crc8. */
uint8_t e2e_crc8_sae_j1850(const uint8_t *data, size_t len, uint8_t init, uint8_t xor_out);

/* The Profile 11 CRC of a frame: over data_id (low byte, high byte), then frame[1..len-1];
 * whatever frame[0] (the CRC byte) holds is ignored. Same as can_dbc.e2e.e2e_crc(data_id, frame, 0). */
uint8_t e2e_crc8(uint16_t data_id, const uint8_t *frame, size_t len);

/* The counter after `counter`: 0..14 rolling, 14 -> 0. */
uint8_t e2e_next_counter(uint8_t counter);

/* Write `counter` into the low nibble of byte 1 (keeping the high nibble) and the CRC into
 * byte 0. Returns 0, or -1 (frame untouched) if len is not 8 or counter is not 0..14. */
int e2e_protect(uint8_t *frame, size_t len, uint16_t data_id, uint8_t counter);

/* Start (or restart) a receiver (E2E_P11CheckInit): last counter 14, so a first counter 0 is OK. */
void e2e_checker_init(e2e_checker_t *checker, uint8_t max_delta_counter);

/* Classify a received counter as E2E_P11Check does (can_dbc.e2e.E2EChecker.check): ERROR
 * (crc_ok false or counter not 0..14) leaves the state untouched; otherwise delta = (counter -
 * last) mod 15 gives REPEATED (0), OK (1), OK_SOME_LOST (<= max delta) or WRONG_SEQUENCE, and the
 * checker takes the counter as its new last one. */
e2e_status_t e2e_check_counter(e2e_checker_t *checker, uint8_t counter, bool crc_ok);

/* CRC and counter check of a whole received frame: ERROR if len is not 8 or the CRC does not
 * match data_id, else e2e_check_counter() with the frame's counter. */
e2e_status_t e2e_check(e2e_checker_t *checker, uint16_t data_id, const uint8_t *frame, size_t len);

#ifdef __cplusplus
}
#endif

#endif /* SELECTOR_BENCH_E2E_H */
