/* E2E protection of the selector-bench bus, AUTOSAR E2E Profile 11: see e2e.h. Mirrors can_dbc/e2e.py. */
#include "e2e.h"

/* Feed bytes into a running CRC-8 (poly 0x1D, MSB first, not reflected; no init, no XOR). */
static uint8_t crc8_feed(uint8_t crc, const uint8_t *data, size_t len)
{
    for (size_t i = 0; i < len; i++) {
        crc ^= data[i];
        for (int bit = 0; bit < 8; bit++) {
            crc = (crc & 0x80u) ? (uint8_t)((crc << 1) ^ E2E_CRC8_POLY) : (uint8_t)(crc << 1);
        }
    }
    return crc;
}

uint8_t e2e_crc8_sae_j1850(const uint8_t *data, size_t len, uint8_t init, uint8_t xor_out)
{
    return (uint8_t)(crc8_feed(init, data, len) ^ xor_out);
}

uint8_t e2e_crc8(uint16_t data_id, const uint8_t *frame, size_t len)
{
    /* Profile 11 chains Crc_CalculateCRC8(.., start 0xFF, not the first call) over the data ID's
     * low and high byte and the bytes after the CRC, then XORs 0xFF: each call's start XOR 0xFF
     * undoes the previous call's final XOR 0xFF, so one register runs from 0x00, no final XOR. */
    const uint8_t id[2] = {(uint8_t)(data_id & 0xFFu), (uint8_t)(data_id >> 8)}; /* low byte first */
    uint8_t crc = crc8_feed(E2E_P11_CRC_START, id, sizeof id);
    if (len > E2E_CRC_BYTE + 1u) { /* bytes 1..len-1: everything but the CRC byte */
        crc = crc8_feed(crc, &frame[E2E_CRC_BYTE + 1u], len - (E2E_CRC_BYTE + 1u));
    }
    return crc;
}

uint8_t e2e_next_counter(uint8_t counter)
{
    return (uint8_t)((counter + 1u) % E2E_COUNTER_MODULUS);
}

int e2e_protect(uint8_t *frame, size_t len, uint16_t data_id, uint8_t counter)
{
    if (len != E2E_FRAME_LENGTH || counter >= E2E_COUNTER_MODULUS) {
        return -1;
    }
    frame[E2E_COUNTER_BYTE] = (uint8_t)((frame[E2E_COUNTER_BYTE] & 0xF0u) | counter);
    frame[E2E_CRC_BYTE] = e2e_crc8(data_id, frame, len); /* last: the CRC covers the counter */
    return 0;
}

void e2e_checker_init(e2e_checker_t *checker, uint8_t max_delta_counter)
{
    checker->max_delta_counter = max_delta_counter;
    checker->last_counter = E2E_CHECK_INITIAL_COUNTER;
}

e2e_status_t e2e_check_counter(e2e_checker_t *checker, uint8_t counter, bool crc_ok)
{
    if (!crc_ok || counter >= E2E_COUNTER_MODULUS) {
        return E2E_STATUS_ERROR; /* a corrupt frame's counter is not trusted: state unchanged */
    }
    uint8_t delta = (uint8_t)((counter + E2E_COUNTER_MODULUS - checker->last_counter) % E2E_COUNTER_MODULUS);
    checker->last_counter = counter;
    if (delta == 0u) {
        return E2E_STATUS_REPEATED;
    }
    if (delta == 1u) {
        return E2E_STATUS_OK;
    }
    if (delta <= checker->max_delta_counter) {
        return E2E_STATUS_OK_SOME_LOST;
    }
    return E2E_STATUS_WRONG_SEQUENCE;
}

e2e_status_t e2e_check(e2e_checker_t *checker, uint16_t data_id, const uint8_t *frame, size_t len)
{
    if (len != E2E_FRAME_LENGTH) {
        return E2E_STATUS_ERROR;
    }
    bool crc_ok = frame[E2E_CRC_BYTE] == e2e_crc8(data_id, frame, len);
    return e2e_check_counter(checker, (uint8_t)(frame[E2E_COUNTER_BYTE] & 0x0Fu), crc_ok);
}
