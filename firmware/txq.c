/* txq.c: the boards' transmit byte ring (see txq.h). Single producer (the firmware), single
 * consumer (the board's drain); head is written only by push, tail only by pop. */
#include "txq.h"

void hemsmc_txq_init(hemsmc_txq *q, uint8_t *storage, size_t size)
{
    q->buf = storage;
    q->size = size;
    q->head = q->tail = 0;
}

size_t hemsmc_txq_used(const hemsmc_txq *q)
{
    const size_t head = q->head, tail = q->tail;
    return head >= tail ? head - tail : q->size - tail + head;
}

size_t hemsmc_txq_free(const hemsmc_txq *q)
{
    return q->size - 1 - hemsmc_txq_used(q);
}

void hemsmc_txq_push(hemsmc_txq *q, const uint8_t *data, size_t n)
{
    size_t head = q->head, k;
    if (n > hemsmc_txq_free(q))
        return;
    for (k = 0; k < n; ++k) {
        q->buf[head] = data[k];
        head = head + 1 == q->size ? 0 : head + 1;
    }
    q->head = head;
}

size_t hemsmc_txq_peek(const hemsmc_txq *q, const uint8_t **data)
{
    const size_t head = q->head, tail = q->tail;
    *data = q->buf + tail;
    return head >= tail ? head - tail : q->size - tail;
}

void hemsmc_txq_pop(hemsmc_txq *q, size_t n)
{
    size_t tail = q->tail + n;
    if (tail >= q->size)
        tail -= q->size;
    q->tail = tail;
}
