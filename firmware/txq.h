/* Transmit queue of a board: a byte ring that hemsmc_hal_uart_write fills and the board drains
 * (from hemsmc_hal_poll or a UART interrupt) as fast as its UART takes bytes. Never waits. */
#ifndef HEMSMC_TXQ_H
#define HEMSMC_TXQ_H

#include <stddef.h>
#include <stdint.h>

typedef struct {
    uint8_t *buf;
    size_t size;                 /* capacity + 1: one slot stays empty to tell full from empty */
    volatile size_t head, tail;  /* head: next write; tail: next byte to send */
} hemsmc_txq;

void hemsmc_txq_init(hemsmc_txq *q, uint8_t *storage, size_t size);
size_t hemsmc_txq_free(const hemsmc_txq *q);
size_t hemsmc_txq_used(const hemsmc_txq *q);
/* Appends n <= free bytes; more is a caller error and nothing is queued. */
void hemsmc_txq_push(hemsmc_txq *q, const uint8_t *data, size_t n);
/* The longest run of queued bytes that is contiguous in memory; 0 when empty. */
size_t hemsmc_txq_peek(const hemsmc_txq *q, const uint8_t **data);
void hemsmc_txq_pop(hemsmc_txq *q, size_t n);

#endif
