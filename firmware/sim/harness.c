/*
 * rover-harness: the board's compiled firmware (an ATmega2560 .elf) under simavr, driven
 * in lockstep by its parent (sitl/firmware_board.py) over stdin/stdout.
 *
 * Theory of operation
 * -------------------
 * The parent owns the world and the clock. Each request says "run the AVR for dt
 * microseconds of AVR time" and carries the world's inputs for that interval; the
 * harness runs the AVR exactly that long (to the instruction), playing the board's
 * peripherals on the wiring of firmware/PROTOCOL.md, and replies with what the AVR
 * did. Nothing here reads the wall clock or sleeps: simavr's usleep-based sleep
 * callback and the UART poll-sleep are switched off, so the AVR runs as fast as the
 * host can go and a run is exactly repeatable.
 *
 * Peripherals, all through simavr's own IRQs:
 *  - UART0 (companion link) and UART1 (GPS): the request's bytes are queued and fed to
 *    the UART's input IRQ one at a time at the line's byte rate (115200 and 38400 baud,
 *    10 bits a byte), holding back while the UART signals XOFF. UART0's output IRQ
 *    collects what the AVR sends; it goes back in the reply.
 *  - I2C (TWI): an MPU-6050 at 0x68 and an HMC5883L at 0x1E, each a register file with
 *    an auto-incrementing pointer (the HMC5883L's wraps 8 -> 3 and 12 -> 0). Their data
 *    registers hold the request's raw values (the MPU-6050's only while it is awake,
 *    PWR_MGMT_1 bit 6 clear; the HMC5883L's in continuous mode, or latched once when
 *    single-measurement mode is written); WHO_AM_I is 0x68, the HMC's ID 'H' '4' '3'.
 *    A device whose "answers" flag is clear does not acknowledge its address (NACK).
 *  - HC-SR04 sonars: trigger pins 30-37 (PC7..PC0, sonar 0 on pin 30) are watched; a
 *    trigger high for at least 10 us then low raises the matching echo pin (A8-A15,
 *    PK0..PK7, PCINT16-23) 450 us later, for 2 d / 343 m/s, or for 38 ms when there
 *    is no echo, or never when the sonar is not fitted. A trigger during an echo is
 *    ignored, as the part does.
 *  - Encoders: the request carries the tick count each wheel should have reached; the
 *    harness walks the quadrature state towards it, one transition at a time spread
 *    evenly over the interval (at least MIN_EDGE_US apart, so a large jump carries on
 *    into the next interval). Forward is A leading B: (A,B) 00 -> 10 -> 11 -> 01.
 *    A tick is --edges-per-tick transitions (4, the default: the firmware counts the
 *    rising edges of A; 2 for one that counts both edges of A).
 *    Left A pin 2 (PE4, INT4), B pin 26 (PA4); right A pin 3 (PE5, INT5), B pin 27 (PA5).
 *  - ADC: A0 and A1 hold the request's millivolts (5 V reference: AVcc = AREF = 5000).
 *  - Outputs are read from the registers, not the pins (simavr 1.6's timers do not
 *    bring pulse-width changes to the pins): OCR1A/B, ICR1, OCR4A/B, ICR4, the timers'
 *    control registers, PORTA/DDRA (H-bridge direction pins 22-25 are PA0..PA3), and
 *    the UART baud registers so that the parent can check the baud rates.
 * A watchdog (or any) reset of the AVR is counted; the peripherals outside the AVR
 * keep their state through it, as on the board.
 *
 * Protocol (all integers little endian)
 * --------
 * Request, parent -> harness (62 bytes, then the UART bytes):
 *    0  u32  magic 0x51544946 ("FITQ")
 *    4  u32  dt_us: AVR microseconds to run (at most 10 000 000)
 *    8  u16  flags: bit 0 the MPU-6050 answers, bit 1 the HMC5883L answers
 *   10  i16 x7  MPU-6050 registers 0x3B..0x48: accel x, y, z, temperature, gyro x, y, z
 *   24  i16 x3  HMC5883L field x, y, z (the harness puts them in the chip's x, z, y order)
 *   30  u16 x2  ADC0 (battery divider), ADC1 (current sensor): millivolts at the pin
 *   34  i32 x2  encoder ticks to reach: left, right
 *   42  u16 x8  sonar 0-7: distance in mm; 0xFFFF no echo (38 ms pulse); 0xFFFE not fitted
 *   58  u16  n0: bytes for UART0 that follow
 *   60  u16  n1: bytes for UART1 that follow them
 *   62  n0 + n1 bytes
 * Reply, harness -> parent (80 bytes, then the UART0 bytes):
 *    0  u32  magic 0x41544946 ("FITA")
 *    4  u64  AVR cycles since power-on (16 per microsecond)
 *   12  u8   simavr cpu state (2 running, 3 sleeping, 7 done, 8 crashed)
 *   13  u8   0
 *   14  u16 x6  OCR1A, OCR1B, ICR1, OCR4A, OCR4B, ICR4
 *   26  u8 x10  TCCR1A, TCCR1B, TCCR4A, TCCR4B, PORTA, DDRA, PORTB, PORTH, UCSR0A, UCSR1A
 *   36  u16 x2  UBRR0, UBRR1
 *   40  u8 x6   MPU-6050 PWR_MGMT_1, GYRO_CONFIG, ACCEL_CONFIG; HMC5883L CRA, CRB, MODE
 *   46  u32  AVR resets (watchdog or other) since power-on
 *   50  u32  sonar triggers accepted
 *   54  u32  I2C bytes read from the MPU-6050
 *   58  u32  I2C bytes read from the HMC5883L
 *   62  u32  UART0 bytes dropped: harness queue full
 *   66  u32  UART1 bytes dropped: harness queue full
 *   70  u32  UART0 output bytes dropped: reply buffer full
 *   74  u32  UART0 bytes fed to the AVR so far
 *   78  u16  n: UART0 bytes the AVR sent during the interval, which follow
 *   80  n bytes
 * EOF on stdin ends the harness (exit 0). A malformed request ends it with exit 3
 * and a message on stderr; nothing but replies is ever written to stdout (stray
 * output of the library goes to stderr).
 *
 * Usage: rover-harness [--edges-per-tick N] [--stats] FIRMWARE.elf
 */
#define _POSIX_C_SOURCE 200809L

#include <errno.h>
#include <signal.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include "avr_adc.h"
#include "avr_extint.h"
#include "avr_ioport.h"
#include "avr_twi.h"
#include "avr_uart.h"
#include "sim_avr.h"
#include "sim_elf.h"
#include "sim_io.h"
#include "sim_irq.h"

#define MCU "atmega2560"
#define FREQ_HZ 16000000u
#define CYCLES_PER_US (FREQ_HZ / 1000000u)
#define MAX_DT_US 10000000u
#define REQ_MAGIC 0x51544946u
#define REP_MAGIC 0x41544946u
#define REQ_HEADER 62
#define REP_HEADER 80
#define QUEUE_SIZE 65536
#define OUT_SIZE 65535
#define MIN_EDGE_US 20u
#define SONARS 8
#define SONAR_NO_ECHO 0xFFFFu
#define SONAR_NOT_FITTED 0xFFFEu
#define ECHO_DELAY_US 450u
#define NO_ECHO_US 38000u
#define TRIG_MIN_US 10u
#define SPEED_OF_SOUND_MPS 343.0

/* Data-space addresses of the registers read back (ATmega2560). */
enum {
    R_PORTA = 0x22,
    R_PORTB = 0x25,
    R_PORTH = 0x102,
    R_DDRA = 0x21,
    R_TCCR1A = 0x80,
    R_TCCR1B = 0x81,
    R_ICR1 = 0x86,
    R_OCR1A = 0x88,
    R_OCR1B = 0x8A,
    R_TCCR4A = 0xA0,
    R_TCCR4B = 0xA1,
    R_ICR4 = 0xA6,
    R_OCR4A = 0xA8,
    R_OCR4B = 0xAA,
    R_UCSR0A = 0xC0,
    R_UBRR0 = 0xC4,
    R_UCSR1A = 0xC8,
    R_UBRR1 = 0xCC,
    R_PCIFR = 0x3B,
    R_TWSR = 0xB9,
    R_TWCR = 0xBC,
    R_PCICR = 0x68,
    R_PCMSK2 = 0x6D,
};
#define PCIE2_BIT 2
#define PCINT2_VECTOR 11

/* MPU-6050 and HMC5883L registers. */
enum {
    MPU_ADDR = 0x68,
    MPU_DATA = 0x3B,
    MPU_DATA_END = 0x48,
    MPU_GYRO_CONFIG = 0x1B,
    MPU_ACCEL_CONFIG = 0x1C,
    MPU_PWR_MGMT_1 = 0x6B,
    MPU_WHO_AM_I = 0x75,
    MPU_SLEEP = 0x40,
    HMC_ADDR = 0x1E,
    HMC_CRA = 0x00,
    HMC_CRB = 0x01,
    HMC_MODE = 0x02,
    HMC_DATA = 0x03,
    HMC_DATA_END = 0x08,
    HMC_STATUS = 0x09,
    HMC_ID = 0x0A,
    HMC_LAST = 0x0C,
};

typedef struct {
    uint8_t buf[QUEUE_SIZE];
    size_t head, len;
} byte_queue;

typedef struct {
    avr_irq_t *input;
    byte_queue queue;
    uint64_t next;   /* cycle at which the next byte may start */
    uint64_t period; /* cycles per byte on the line */
    int xoff;
    uint32_t dropped;
    uint32_t fed;
} uart_feed;

typedef struct {
    avr_irq_t *a, *b;
    int64_t pos, target; /* quadrature transitions */
    uint64_t next, interval;
} encoder;

enum { ECHO_IDLE, ECHO_WAITING, ECHO_HIGH };

typedef struct {
    avr_irq_t *echo;
    uint16_t mm;
    int trig_high;
    uint64_t trig_rise;
    int state;
    uint64_t start, end;
} sonar;

typedef struct i2c_device {
    uint8_t addr;
    int answering;
    uint8_t regs[128];
    uint8_t ptr;
    uint8_t world[6 * 2 + 2]; /* the request's data registers, big endian */
    uint32_t bytes_read;
    void (*wrote)(struct i2c_device *dev, uint8_t reg);
    uint8_t (*after)(uint8_t ptr);
    int (*writable)(uint8_t reg);
} i2c_device;

typedef struct {
    avr_t *avr;
    avr_irq_t *twi_in;
    avr_irq_t *adc[2];
    avr_int_vector_t pcint2; /* ours when simavr's port K has no pin-change interrupt */
    int own_pcint2;
    uart_feed uart[2];
    encoder enc[2];
    sonar sonars[SONARS];
    i2c_device mpu, hmc;
    i2c_device *selected;
    int first_byte;
    int sla_w; /* an SLA+W has gone out and its acknowledge is not yet in TWSR */
    int64_t edges_per_tick;
    uint64_t end_cycle;
    int resched;
    int reset_pending;
    uint32_t resets, triggers;
    uint8_t out[OUT_SIZE];
    size_t out_len;
    uint32_t out_dropped;
    void (*core_reset)(struct avr_t *avr);
    uint8_t driven_mask[12], driven_value[12]; /* ports A..L */
} harness;

static harness h; /* one per process: simavr's reset hook takes no parameter */
static int proto_in = 0, proto_out = -1;

static void die(int code, const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    fputs("rover-harness: ", stderr);
    vfprintf(stderr, fmt, ap);
    fputc('\n', stderr);
    va_end(ap);
    exit(code);
}

/* ---- little-endian fields ---- */

static uint16_t get16(const uint8_t *p) {
    return (uint16_t)(p[0] | (p[1] << 8));
}
static uint32_t get32(const uint8_t *p) {
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) |
           ((uint32_t)p[3] << 24);
}
static void put16(uint8_t *p, uint16_t v) {
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
}
static void put32(uint8_t *p, uint32_t v) {
    for (int i = 0; i < 4; i++) p[i] = (uint8_t)(v >> (8 * i));
}
static void put64(uint8_t *p, uint64_t v) {
    for (int i = 0; i < 8; i++) p[i] = (uint8_t)(v >> (8 * i));
}
static uint16_t reg16(const avr_t *avr, unsigned addr) {
    return (uint16_t)(avr->data[addr] | (avr->data[addr + 1] << 8));
}

/* ---- byte queue ---- */

static size_t queue_push(byte_queue *q, const uint8_t *data, size_t n) {
    size_t room = QUEUE_SIZE - q->len;
    size_t take = n < room ? n : room;
    for (size_t i = 0; i < take; i++) q->buf[(q->head + q->len + i) % QUEUE_SIZE] = data[i];
    q->len += take;
    return n - take;
}

static uint8_t queue_pop(byte_queue *q) {
    uint8_t b = q->buf[q->head];
    q->head = (q->head + 1) % QUEUE_SIZE;
    q->len--;
    return b;
}

/* ---- UARTs ---- */

static void uart0_out_hook(struct avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq;
    (void)param;
    if (h.out_len < OUT_SIZE)
        h.out[h.out_len++] = (uint8_t)value;
    else
        h.out_dropped++;
}

static void xoff_hook(struct avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq;
    (void)value;
    ((uart_feed *)param)->xoff = 1;
}

static void xon_hook(struct avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq;
    (void)value;
    ((uart_feed *)param)->xoff = 0;
}

static void uart_setup(avr_t *avr, char name, uart_feed *f, uint32_t baud) {
    uint32_t flags = 0;
    avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS(name), &flags);
    flags &= ~(uint32_t)(AVR_UART_FLAG_POLL_SLEEP | AVR_UART_FLAG_STDIO);
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS(name), &flags);
    f->input = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ(name), UART_IRQ_INPUT);
    avr_irq_t *xon = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ(name), UART_IRQ_OUT_XON);
    avr_irq_t *xoff = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ(name), UART_IRQ_OUT_XOFF);
    if (!f->input || !xon || !xoff) die(4, "UART%c has no IRQs in this simavr", name);
    avr_irq_register_notify(xon, xon_hook, f);
    avr_irq_register_notify(xoff, xoff_hook, f);
    f->period = (uint64_t)FREQ_HZ * 10u / baud;
}

/* ---- I2C devices ---- */

static uint8_t mpu_after(uint8_t ptr) {
    return (uint8_t)((ptr + 1) & 0x7F);
}

static int mpu_writable(uint8_t reg) {
    return !(reg >= MPU_DATA && reg <= MPU_DATA_END) && reg != MPU_WHO_AM_I;
}

static void mpu_refresh(i2c_device *dev) {
    if (!(dev->regs[MPU_PWR_MGMT_1] & MPU_SLEEP))
        memcpy(dev->regs + MPU_DATA, dev->world, 14);
}

static void mpu_wrote(i2c_device *dev, uint8_t reg) {
    if (reg == MPU_PWR_MGMT_1) mpu_refresh(dev); /* woken: the next sample is there at once */
}

static uint8_t hmc_after(uint8_t ptr) {
    if (ptr == HMC_DATA_END) return HMC_DATA;
    if (ptr >= HMC_LAST) return 0;
    return (uint8_t)(ptr + 1);
}

static int hmc_writable(uint8_t reg) {
    return reg <= HMC_MODE;
}

static void hmc_latch(i2c_device *dev) {
    memcpy(dev->regs + HMC_DATA, dev->world, 6);
}

static void hmc_wrote(i2c_device *dev, uint8_t reg) {
    if (reg != HMC_MODE) return;
    uint8_t mode = dev->regs[HMC_MODE] & 0x03;
    if (mode <= 0x01) hmc_latch(dev);
    if (mode == 0x01) /* single measurement, then idle */
        dev->regs[HMC_MODE] = (uint8_t)((dev->regs[HMC_MODE] & ~0x03) | 0x03);
}

static void hmc_refresh(i2c_device *dev) {
    if ((dev->regs[HMC_MODE] & 0x03) == 0x00) hmc_latch(dev);
}

static void twi_reply(uint8_t msg, uint8_t addr, uint8_t data) {
    avr_raise_irq(h.twi_in, avr_twi_irq_msg(msg, addr, data));
}

static void twi_hook(struct avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq;
    (void)param;
    avr_twi_msg_irq_t m;
    m.u.v = value;
    uint8_t msg = (uint8_t)m.u.twi.msg, addr = (uint8_t)m.u.twi.addr;
    if (msg & (TWI_COND_STOP | TWI_COND_WRITE | TWI_COND_READ)) h.sla_w = 0;
    if (msg & TWI_COND_STOP) h.selected = NULL;
    if (msg & TWI_COND_START) {
        h.sla_w = !(addr & 1);
        h.selected = NULL;
        i2c_device *devs[2] = {&h.mpu, &h.hmc};
        for (int i = 0; i < 2; i++) {
            if (devs[i]->answering && (addr >> 1) == devs[i]->addr) {
                h.selected = devs[i];
                h.first_byte = !(addr & 1);
                twi_reply(TWI_COND_ACK, addr, 1);
            }
        }
    }
    i2c_device *dev = h.selected;
    if (!dev) return;
    if (msg & TWI_COND_WRITE) {
        twi_reply(TWI_COND_ACK, addr, 1);
        uint8_t data = (uint8_t)m.u.twi.data;
        if (h.first_byte) {
            dev->ptr = data & 0x7F;
            h.first_byte = 0;
        } else {
            if (dev->writable(dev->ptr)) {
                dev->regs[dev->ptr] = data;
                dev->wrote(dev, dev->ptr);
            }
            dev->ptr = dev->after(dev->ptr);
        }
    }
    if (msg & TWI_COND_READ) {
        twi_reply(TWI_COND_READ, addr, dev->regs[dev->ptr]);
        dev->bytes_read++;
        dev->ptr = dev->after(dev->ptr);
    }
}

/*
 * simavr 1.6 reports the acknowledge of SLA+W as a data byte's (0x28, NACK 0x30)
 * instead of 0x18 (NACK 0x20). The status is put right as it is set, before the AVR
 * can read TWSR.
 */
static void twi_status_hook(struct avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq;
    (void)param;
    if (!h.sla_w) return;
    h.sla_w = 0;
    uint8_t fixed = value == 0x28 ? 0x18 : value == 0x30 ? 0x20 : (uint8_t)value;
    h.avr->data[R_TWSR] = (uint8_t)((h.avr->data[R_TWSR] & 0x07) | fixed);
}

/*
 * simavr 1.6 leaves TWINT set in TWCR when the AVR writes a one to it, so a polled
 * driver's "wait for TWINT" returns at once with the previous status. The part clears
 * it: the bit is cleared here after simavr's own TWCR handler has run; simavr sets it
 * again when the operation completes.
 */
static void twcr_write(struct avr_t *avr, avr_io_addr_t addr, uint8_t v, void *param) {
    (void)param;
    if (v & 0x80) avr->data[addr] &= 0x7F;
}

static void devices_init(void) {
    memset(&h.mpu, 0, sizeof h.mpu);
    h.mpu.addr = MPU_ADDR;
    h.mpu.regs[MPU_WHO_AM_I] = 0x68;
    h.mpu.regs[MPU_PWR_MGMT_1] = MPU_SLEEP; /* the chip powers up asleep */
    h.mpu.after = mpu_after;
    h.mpu.writable = mpu_writable;
    h.mpu.wrote = mpu_wrote;
    memset(&h.hmc, 0, sizeof h.hmc);
    h.hmc.addr = HMC_ADDR;
    h.hmc.regs[HMC_CRA] = 0x10;
    h.hmc.regs[HMC_CRB] = 0x20;
    h.hmc.regs[HMC_MODE] = 0x01;
    h.hmc.regs[HMC_STATUS] = 0x01; /* RDY */
    h.hmc.regs[HMC_ID] = 'H';
    h.hmc.regs[HMC_ID + 1] = '4';
    h.hmc.regs[HMC_ID + 2] = '3';
    h.hmc.after = hmc_after;
    h.hmc.writable = hmc_writable;
    h.hmc.wrote = hmc_wrote;
}

/* ---- pins ---- */

/*
 * A pin the harness drives is declared "external" to simavr's port with its level:
 * otherwise every write to the port re-raises an input whose PORT bit is set (a
 * pull-up, as INPUT_PULLUP leaves it) to 1, over the level driven here.
 */
static void drive_pin(avr_irq_t *irq, char port, uint8_t bit, int level) {
    int p = port - 'A';
    uint8_t mask = (uint8_t)(1u << bit);
    h.driven_mask[p] |= mask;
    h.driven_value[p] = (uint8_t)(level ? h.driven_value[p] | mask : h.driven_value[p] & ~mask);
    avr_ioport_external_t ext = {.name = (unsigned long)port & 0x7F,
                                 .mask = h.driven_mask[p],
                                 .value = h.driven_value[p]};
    avr_ioctl(h.avr, AVR_IOCTL_IOPORT_SET_EXTERNAL(port), &ext);
    avr_raise_irq(irq, (uint32_t)(level != 0));
}

/* ---- sonars ---- */

static void trig_hook(struct avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq;
    sonar *s = param;
    uint64_t now = h.avr->cycle;
    int high = value != 0;
    if (high == s->trig_high) return;
    s->trig_high = high;
    if (high) {
        s->trig_rise = now;
        return;
    }
    if (now - s->trig_rise < (uint64_t)TRIG_MIN_US * CYCLES_PER_US) return;
    if (s->state != ECHO_IDLE || s->mm == SONAR_NOT_FITTED) return;
    uint64_t width;
    if (s->mm == SONAR_NO_ECHO)
        width = (uint64_t)NO_ECHO_US * CYCLES_PER_US;
    else
        width = (uint64_t)(2.0 * s->mm / 1000.0 / SPEED_OF_SOUND_MPS * FREQ_HZ + 0.5);
    s->start = now + (uint64_t)ECHO_DELAY_US * CYCLES_PER_US;
    s->end = s->start + width;
    s->state = ECHO_WAITING;
    h.triggers++;
    h.resched = 1;
}

/*
 * simavr 1.6 gives the ATmega2560's port K no pin-change interrupt, so PCINT16-23 are
 * raised here, as the part does: PCIF2 on any change of a pin whose PCMSK2 bit is set,
 * the interrupt when PCIE2 is set.
 */
static void echo_level(int i, int level) {
    drive_pin(h.sonars[i].echo, 'K', (uint8_t)i, level);
    if (h.own_pcint2 && (h.avr->data[R_PCMSK2] & (1u << i))) avr_raise_interrupt(h.avr, &h.pcint2);
}

/* ---- encoders ---- */

static void encoder_pins(int wheel) {
    static const uint8_t a_of[4] = {0, 1, 1, 0}, b_of[4] = {0, 0, 1, 1};
    encoder *e = &h.enc[wheel];
    int phase = (int)(((e->pos % 4) + 4) % 4);
    drive_pin(e->a, 'E', (uint8_t)(4 + wheel), a_of[phase]);
    drive_pin(e->b, 'A', (uint8_t)(4 + wheel), b_of[phase]);
}

static void encoder_aim(encoder *e, int64_t target, uint64_t now, uint64_t dt) {
    int was_moving = e->pos != e->target;
    e->target = target;
    int64_t delta = e->target - e->pos;
    if (delta == 0) return;
    uint64_t steps = (uint64_t)(delta < 0 ? -delta : delta);
    uint64_t interval = dt / steps;
    uint64_t min = (uint64_t)MIN_EDGE_US * CYCLES_PER_US;
    e->interval = interval < min ? min : interval;
    if (!was_moving || e->next < now) e->next = now + e->interval;
}

/* ---- the run ---- */

static void core_reset_hook(struct avr_t *avr) {
    if (h.core_reset) h.core_reset(avr);
    h.resets++;
    h.reset_pending = 1;
}

/* The core's sleep callback: simavr's own usleeps to keep to wall time; lockstep must not. */
static void no_sleep(struct avr_t *avr, avr_cycle_count_t how_long) {
    (void)avr;
    (void)how_long;
}

static avr_cycle_count_t wake_timer(struct avr_t *avr, avr_cycle_count_t when, void *param) {
    (void)avr;
    (void)when;
    (void)param;
    return 0;
}

/*
 * After a reset the AVR's pin registers are cleared: put the outside levels back.
 * simavr's external interrupts come out of every reset with "strict level triggering"
 * on: a pin held low while INTn's sense bits are still 00 (as they are at reset) starts
 * a poll that re-raises INTn every cycle for as long as the pin stays low, whatever
 * the firmware later writes to EICRB. It is switched off (level mode then acts on the
 * falling edge) before any pin is driven.
 */
static void restore_inputs(void) {
    h.reset_pending = 0;
    for (uint8_t i = 0; i < 8; i++) avr_extint_set_strict_lvl_trig(h.avr, i, 0);
    if (h.own_pcint2) h.pcint2.pending = 0;
    for (int i = 0; i < 2; i++) {
        encoder_pins(i);
        h.uart[i].xoff = 0;
    }
    for (int i = 0; i < SONARS; i++)
        drive_pin(h.sonars[i].echo, 'K', (uint8_t)i, h.sonars[i].state == ECHO_HIGH);
}

static uint64_t process_events(uint64_t now) {
    uint64_t next = UINT64_MAX;
    for (int i = 0; i < 2; i++) {
        uart_feed *f = &h.uart[i];
        if (f->queue.len && f->next <= now) {
            if (!f->xoff) {
                avr_raise_irq(f->input, queue_pop(&f->queue));
                f->fed++;
            }
            f->next = now + f->period;
        }
        if (f->queue.len && f->next < next) next = f->next;
    }
    for (int i = 0; i < 2; i++) {
        encoder *e = &h.enc[i];
        if (e->pos != e->target && e->next <= now) {
            e->pos += e->target > e->pos ? 1 : -1;
            encoder_pins(i);
            e->next = now + e->interval;
        }
        if (e->pos != e->target && e->next < next) next = e->next;
    }
    for (int i = 0; i < SONARS; i++) {
        sonar *s = &h.sonars[i];
        if (s->state == ECHO_WAITING && s->start <= now) {
            echo_level(i, 1);
            s->state = ECHO_HIGH;
        }
        if (s->state == ECHO_HIGH && s->end <= now) {
            echo_level(i, 0);
            s->state = ECHO_IDLE;
        }
        if (s->state == ECHO_WAITING && s->start < next) next = s->start;
        if (s->state == ECHO_HIGH && s->end < next) next = s->end;
    }
    return next;
}

static int run_until(uint64_t end) {
    avr_t *avr = h.avr;
    for (;;) {
        if (h.reset_pending) restore_inputs();
        uint64_t now = avr->cycle;
        uint64_t next = process_events(now);
        if (now >= end) return avr->state;
        if (next > end) next = end;
        /* A sleeping core jumps to its next cycle timer: make sure one is due at `next`. */
        avr_cycle_timer_register(avr, next - now, wake_timer, NULL);
        h.resched = 0;
        while (avr->cycle < next && !h.resched && !h.reset_pending) {
            int state = avr_run(avr);
            if (state == cpu_Done || state == cpu_Crashed) return state;
        }
    }
}

/* ---- I/O with the parent ---- */

static int read_exact(uint8_t *buf, size_t n) {
    size_t got = 0;
    while (got < n) {
        ssize_t r = read(proto_in, buf + got, n - got);
        if (r == 0) return got == 0 ? 0 : -1;
        if (r < 0) {
            if (errno == EINTR) continue;
            return -1;
        }
        got += (size_t)r;
    }
    return 1;
}

static void write_exact(const uint8_t *buf, size_t n) {
    size_t done = 0;
    while (done < n) {
        ssize_t w = write(proto_out, buf + done, n - done);
        if (w < 0) {
            if (errno == EINTR) continue;
            die(5, "cannot write the reply: %s", strerror(errno));
        }
        done += (size_t)w;
    }
}

static void be16_into(uint8_t *dst, uint16_t v) {
    dst[0] = (uint8_t)(v >> 8);
    dst[1] = (uint8_t)v;
}

static void apply_request(const uint8_t *r, const uint8_t *bytes, uint64_t start, uint64_t dt) {
    uint16_t flags = get16(r + 8);
    h.mpu.answering = (flags & 1) != 0;
    h.hmc.answering = (flags & 2) != 0;
    for (int i = 0; i < 7; i++) be16_into(h.mpu.world + 2 * i, get16(r + 10 + 2 * i));
    mpu_refresh(&h.mpu);
    uint16_t mx = get16(r + 24), my = get16(r + 26), mz = get16(r + 28);
    be16_into(h.hmc.world, mx);
    be16_into(h.hmc.world + 2, mz);
    be16_into(h.hmc.world + 4, my);
    hmc_refresh(&h.hmc);
    for (int i = 0; i < 2; i++) avr_raise_irq(h.adc[i], get16(r + 30 + 2 * i));
    for (int i = 0; i < 2; i++) {
        int64_t ticks = (int32_t)get32(r + 34 + 4 * i);
        encoder_aim(&h.enc[i], ticks * h.edges_per_tick, start, dt);
    }
    for (int i = 0; i < SONARS; i++) h.sonars[i].mm = get16(r + 42 + 2 * i);
    uint16_t n0 = get16(r + 58), n1 = get16(r + 60);
    h.uart[0].dropped += (uint32_t)queue_push(&h.uart[0].queue, bytes, n0);
    h.uart[1].dropped += (uint32_t)queue_push(&h.uart[1].queue, bytes + n0, n1);
}

static void send_reply(int state) {
    static uint8_t rep[REP_HEADER + OUT_SIZE];
    const avr_t *avr = h.avr;
    memset(rep, 0, REP_HEADER);
    put32(rep, REP_MAGIC);
    put64(rep + 4, avr->cycle);
    rep[12] = (uint8_t)state;
    static const unsigned regs16[6] = {R_OCR1A, R_OCR1B, R_ICR1, R_OCR4A, R_OCR4B, R_ICR4};
    for (int i = 0; i < 6; i++) put16(rep + 14 + 2 * i, reg16(avr, regs16[i]));
    static const unsigned regs8[10] = {R_TCCR1A, R_TCCR1B, R_TCCR4A, R_TCCR4B, R_PORTA,
                                       R_DDRA,   R_PORTB,  R_PORTH,  R_UCSR0A, R_UCSR1A};
    for (int i = 0; i < 10; i++) rep[26 + i] = avr->data[regs8[i]];
    put16(rep + 36, (uint16_t)(reg16(avr, R_UBRR0) & 0x0FFF));
    put16(rep + 38, (uint16_t)(reg16(avr, R_UBRR1) & 0x0FFF));
    rep[40] = h.mpu.regs[MPU_PWR_MGMT_1];
    rep[41] = h.mpu.regs[MPU_GYRO_CONFIG];
    rep[42] = h.mpu.regs[MPU_ACCEL_CONFIG];
    rep[43] = h.hmc.regs[HMC_CRA];
    rep[44] = h.hmc.regs[HMC_CRB];
    rep[45] = h.hmc.regs[HMC_MODE];
    const uint32_t counters[8] = {h.resets,          h.triggers,        h.mpu.bytes_read,
                                  h.hmc.bytes_read,  h.uart[0].dropped, h.uart[1].dropped,
                                  h.out_dropped,     h.uart[0].fed};
    for (int i = 0; i < 8; i++) put32(rep + 46 + 4 * i, counters[i]);
    put16(rep + 78, (uint16_t)h.out_len);
    memcpy(rep + REP_HEADER, h.out, h.out_len);
    write_exact(rep, REP_HEADER + h.out_len);
    h.out_len = 0;
}

static void quiet_logger(struct avr_t *avr, const int level, const char *format, va_list ap) {
    if (avr && level > avr->log) return;
    vfprintf(stderr, format, ap);
}

static void setup_pins(avr_t *avr) {
    h.enc[0].a = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('E'), 4);
    h.enc[0].b = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('A'), 4);
    h.enc[1].a = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('E'), 5);
    h.enc[1].b = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('A'), 5);
    for (int i = 0; i < SONARS; i++) {
        sonar *s = &h.sonars[i];
        s->mm = SONAR_NOT_FITTED;
        s->echo = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('K'), i);
        avr_irq_t *trig = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('C'), 7 - i);
        if (!s->echo || !trig) die(4, "no port C/K pin IRQs in this simavr");
        avr_irq_register_notify(trig, trig_hook, s);
    }
    for (int i = 0; i < 2; i++) {
        if (!h.enc[i].a || !h.enc[i].b) die(4, "no port A/E pin IRQs in this simavr");
        h.adc[i] = avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_ADC0 + i);
        if (!h.adc[i]) die(4, "no ADC IRQs in this simavr");
    }
    /* simavr 1.6 files port B's pin-change interrupt (PCIE0/PCIF0) under vector 11,
     * which is PCINT2's, and gives port K none: PCINT2 is taken over here. */
    const avr_int_vector_t *v11 = avr->interrupts.vector[PCINT2_VECTOR];
    if (!v11 || v11->enable.reg != R_PCICR || v11->enable.bit != PCIE2_BIT) {
        avr_int_vector_t v = {
            .vector = PCINT2_VECTOR,
            .enable = AVR_IO_REGBIT(R_PCICR, PCIE2_BIT),
            .raised = AVR_IO_REGBIT(R_PCIFR, PCIE2_BIT),
        };
        h.pcint2 = v;
        avr_register_vector(avr, &h.pcint2);
        h.own_pcint2 = 1;
    }
    h.twi_in = avr_io_getirq(avr, AVR_IOCTL_TWI_GETIRQ(0), TWI_IRQ_INPUT);
    avr_irq_t *twi_out = avr_io_getirq(avr, AVR_IOCTL_TWI_GETIRQ(0), TWI_IRQ_OUTPUT);
    if (!h.twi_in || !twi_out) die(4, "no TWI IRQs in this simavr");
    avr_irq_register_notify(twi_out, twi_hook, NULL);
    avr_irq_t *twi_status = avr_io_getirq(avr, AVR_IOCTL_TWI_GETIRQ(0), TWI_IRQ_STATUS);
    if (!twi_status) die(4, "no TWI status IRQ in this simavr");
    avr_irq_register_notify(twi_status, twi_status_hook, NULL);
    avr_register_io_write(avr, R_TWCR, twcr_write, NULL);
    avr_irq_t *out = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT);
    if (!out) die(4, "no UART0 output IRQ in this simavr");
    avr_irq_register_notify(out, uart0_out_hook, NULL);
    restore_inputs();
}

static double wall_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + ts.tv_nsec * 1e-9;
}

int main(int argc, char **argv) {
    const char *elf = NULL;
    int stats = 0;
    h.edges_per_tick = 4;
    for (int i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "--edges-per-tick") && i + 1 < argc) {
            h.edges_per_tick = strtol(argv[++i], NULL, 10);
            if (h.edges_per_tick < 1 || h.edges_per_tick > 4) die(2, "--edges-per-tick: 1 to 4");
        } else if (!strcmp(argv[i], "--stats")) {
            stats = 1;
        } else if (argv[i][0] == '-' || elf) {
            die(2, "usage: rover-harness [--edges-per-tick N] [--stats] FIRMWARE.elf");
        } else {
            elf = argv[i];
        }
    }
    if (!elf) die(2, "usage: rover-harness [--edges-per-tick N] [--stats] FIRMWARE.elf");
    /* Only replies go to the parent: the library's own prints land on stderr. */
    proto_out = dup(STDOUT_FILENO);
    if (proto_out < 0 || dup2(STDERR_FILENO, STDOUT_FILENO) < 0) die(5, "cannot set up stdout");
    signal(SIGPIPE, SIG_IGN);
    avr_global_logger_set(quiet_logger);

    static elf_firmware_t fw;
    if (elf_read_firmware(elf, &fw) != 0) die(2, "cannot read %s", elf);
    avr_t *avr = avr_make_mcu_by_name(MCU);
    if (!avr) die(4, "simavr has no %s", MCU);
    avr_init(avr);
    avr->log = LOG_ERROR;
    avr_load_firmware(avr, &fw);
    avr->frequency = FREQ_HZ;
    avr->vcc = avr->avcc = avr->aref = 5000;
    avr->sleep = no_sleep;
    h.avr = avr;
    h.core_reset = avr->reset;
    avr->reset = core_reset_hook;
    devices_init();
    uart_setup(avr, '0', &h.uart[0], 115200);
    uart_setup(avr, '1', &h.uart[1], 38400);
    for (char name = '2'; name <= '3'; name++) {
        uint32_t flags = 0;
        if (avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS(name), &flags) == 0) {
            flags &= ~(uint32_t)(AVR_UART_FLAG_POLL_SLEEP | AVR_UART_FLAG_STDIO);
            avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS(name), &flags);
        }
    }
    setup_pins(avr);

    static uint8_t req[REQ_HEADER];
    static uint8_t bytes[2 * 65535];
    double wall = 0.0;
    uint64_t run_cycles = 0;
    int state = avr->state;
    for (;;) {
        int got = read_exact(req, REQ_HEADER);
        if (got == 0) break;
        if (got < 0) die(3, "request cut short");
        if (get32(req) != REQ_MAGIC) die(3, "bad request magic %08x", get32(req));
        uint32_t dt_us = get32(req + 4);
        if (dt_us > MAX_DT_US) die(3, "dt_us %u beyond %u", dt_us, MAX_DT_US);
        size_t n = (size_t)get16(req + 58) + get16(req + 60);
        if (n && read_exact(bytes, n) != 1) die(3, "request bytes cut short");
        uint64_t dt = (uint64_t)dt_us * CYCLES_PER_US;
        uint64_t start = avr->cycle;
        apply_request(req, bytes, start, dt);
        h.end_cycle += dt;
        if (state != cpu_Done && state != cpu_Crashed) {
            double t0 = stats ? wall_s() : 0.0;
            state = run_until(h.end_cycle);
            if (stats) {
                wall += wall_s() - t0;
                run_cycles += dt;
            }
        }
        send_reply(state);
    }
    if (stats && wall > 0.0)
        fprintf(stderr, "rover-harness: %.3f AVR s in %.3f wall s: %.2f AVR s per wall s\n",
                (double)run_cycles / FREQ_HZ, wall, (double)run_cycles / FREQ_HZ / wall);
    avr_terminate(avr);
    free(fw.flash);
    free(fw.eeprom);
    return 0;
}
