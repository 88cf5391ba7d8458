/*
 * testprog: a small ATmega2560 program that exercises every pin and peripheral the
 * firmware-in-the-loop harness (../harness.c) drives, on the board's wiring of
 * firmware/PROTOCOL.md. It lets the harness be tested without the real firmware.
 *
 * It answers one-letter commands on UART0 (115200 baud) with one text line each:
 *
 *   X<b>    echo:               "X" <b>
 *   I       read the MPU-6050:  "I<who> <ax> <ay> <az> <temp> <gx> <gy> <gz>" or "I-" (NACK)
 *   M       read the HMC5883L:  "M<id> <x> <y> <z>" or "M-" (NACK)
 *   P<n>    fire sonar n:       "P<n> <echo width us>" or "P<n> -" (no pulse within 60 ms)
 *   E       encoder counts:     "E<left> <right>" (rising edges of A; B low there is forward)
 *   A       battery ADC (A0):   "A<raw 0-1023>"
 *   G       GPS bytes (UART1):  "G<n>:" followed by the n bytes received since the last G
 *   L<v> R<v>  H-bridge sides, v a signed byte in [-100, 100] % (OCR4A/B, pins 22-25)
 *   S<v> T<v>  steering / ESC, v in [-100, 100] % (OCR1A/B: 1500 + 5 v us)
 *   W       hang with the hardware watchdog armed (250 ms): the AVR resets
 *
 * At start-up it sends "ready\n". Plain C, no Arduino core.
 */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/wdt.h>
#include <stdint.h>
#include <stdlib.h>
#include <util/delay.h>

#define RX0_SIZE 64
#define RX1_SIZE 256

static volatile uint8_t rx0[RX0_SIZE];
static volatile uint8_t rx0_head, rx0_tail;
static volatile uint8_t rx1[RX1_SIZE];
static volatile uint8_t rx1_head, rx1_tail;
static volatile int32_t enc_left, enc_right;
static volatile uint16_t echo_rise[8], echo_width[8];
static volatile uint8_t echo_done, last_k;

ISR(USART0_RX_vect) {
    uint8_t b = UDR0;
    uint8_t next = (uint8_t)((rx0_head + 1) % RX0_SIZE);
    if (next != rx0_tail) {
        rx0[rx0_head] = b;
        rx0_head = next;
    }
}

ISR(USART1_RX_vect) {
    uint8_t b = UDR1;
    uint8_t next = (uint8_t)(rx1_head + 1); /* RX1_SIZE is 256: wraps by itself */
    if (next != rx1_tail) {
        rx1[rx1_head] = b;
        rx1_head = next;
    }
}

/* Counted on the rising edge of A; B low there is forward (A leads B). */
ISR(INT4_vect) {
    enc_left += (PINA & (1 << 4)) ? -1 : 1;
}

ISR(INT5_vect) {
    enc_right += (PINA & (1 << 5)) ? -1 : 1;
}

/* Echo lines A8-A15 (PK0-PK7), timed on Timer 5 (4 us ticks). */
ISR(PCINT2_vect) {
    uint16_t t = TCNT5;
    uint8_t k = PINK;
    uint8_t changed = k ^ last_k;
    last_k = k;
    for (uint8_t i = 0; i < 8; i++) {
        uint8_t bit = (uint8_t)(1u << i);
        if (!(changed & bit)) continue;
        if (k & bit) {
            echo_rise[i] = t;
        } else {
            echo_width[i] = (uint16_t)(t - echo_rise[i]);
            echo_done |= bit;
        }
    }
}

static void put(uint8_t b) {
    while (!(UCSR0A & (1 << UDRE0))) {
    }
    UDR0 = b;
}

static void puts0(const char *s) {
    while (*s) put((uint8_t)*s++);
}

static void putl(int32_t v) {
    char buf[12];
    ltoa(v, buf, 10);
    puts0(buf);
}

static int get(void) {
    uint16_t spins = 0;
    while (rx0_head == rx0_tail) {
        if (++spins == 0) return -1; /* about 60 ms without a byte */
        _delay_us(1);
    }
    uint8_t b = rx0[rx0_tail];
    rx0_tail = (uint8_t)((rx0_tail + 1) % RX0_SIZE);
    return b;
}

/* ---- TWI master, polled, with a bounded wait ---- */

static uint8_t twi_wait(void) {
    uint16_t spins = 0;
    while (!(TWCR & (1 << TWINT))) {
        if (++spins == 0) return 0;
    }
    return TWSR & 0xF8;
}

static uint8_t twi_start(void) {
    TWCR = (1 << TWINT) | (1 << TWSTA) | (1 << TWEN);
    return twi_wait();
}

static uint8_t twi_send(uint8_t b) {
    TWDR = b;
    TWCR = (1 << TWINT) | (1 << TWEN);
    return twi_wait();
}

static uint8_t twi_recv(uint8_t ack) {
    TWCR = (uint8_t)((1 << TWINT) | (1 << TWEN) | (ack ? (1 << TWEA) : 0));
    twi_wait();
    return TWDR;
}

static void twi_stop(void) {
    TWCR = (1 << TWINT) | (1 << TWSTO) | (1 << TWEN);
}

static int twi_write_reg(uint8_t addr, uint8_t reg, uint8_t value) {
    int ok = twi_start() == 0x08 && twi_send((uint8_t)(addr << 1)) == 0x18 &&
             twi_send(reg) == 0x28 && twi_send(value) == 0x28;
    twi_stop();
    return ok;
}

static int twi_read_regs(uint8_t addr, uint8_t reg, uint8_t *buf, uint8_t n) {
    int ok = twi_start() == 0x08 && twi_send((uint8_t)(addr << 1)) == 0x18 &&
             twi_send(reg) == 0x28 && twi_start() == 0x10 &&
             twi_send((uint8_t)((addr << 1) | 1)) == 0x40;
    if (ok) {
        for (uint8_t i = 0; i < n; i++) buf[i] = twi_recv(i + 1 < n);
    }
    twi_stop();
    return ok;
}

static int16_t be16(const uint8_t *p) {
    return (int16_t)(((uint16_t)p[0] << 8) | p[1]);
}

static void cmd_imu(void) {
    uint8_t who, d[14];
    if (!twi_write_reg(0x68, 0x6B, 0x00) || !twi_write_reg(0x68, 0x1B, 0x08) ||
        !twi_write_reg(0x68, 0x1C, 0x08) || !twi_read_regs(0x68, 0x75, &who, 1) ||
        !twi_read_regs(0x68, 0x3B, d, 14)) {
        puts0("I-\n");
        return;
    }
    put('I');
    putl(who);
    for (uint8_t i = 0; i < 7; i++) {
        put(' ');
        putl(be16(d + 2 * i));
    }
    put('\n');
}

static void cmd_mag(void) {
    uint8_t id[3], d[6];
    if (!twi_write_reg(0x1E, 0x00, 0x70) || !twi_write_reg(0x1E, 0x01, 0x20) ||
        !twi_write_reg(0x1E, 0x02, 0x00) || !twi_read_regs(0x1E, 0x0A, id, 3) ||
        !twi_read_regs(0x1E, 0x03, d, 6)) {
        puts0("M-\n");
        return;
    }
    put('M');
    put(id[0]);
    put(id[1]);
    put(id[2]);
    put(' ');
    putl(be16(d)); /* X */
    put(' ');
    putl(be16(d + 4)); /* Y comes after Z on this chip */
    put(' ');
    putl(be16(d + 2)); /* Z */
    put('\n');
}

static void cmd_ping(uint8_t n) {
    if (n > 7) return;
    uint8_t bit = (uint8_t)(1u << n);
    uint8_t trig = (uint8_t)(1u << (7 - n)); /* pin 30 is PC7, pin 37 PC0 */
    cli();
    echo_done &= (uint8_t)~bit;
    sei();
    PORTC |= trig;
    _delay_us(12);
    PORTC &= (uint8_t)~trig;
    uint16_t start = TCNT5;
    while (!(echo_done & bit) && (uint16_t)(TCNT5 - start) < 15000) {
    }
    put('P');
    putl(n);
    put(' ');
    if (echo_done & bit) {
        putl((int32_t)echo_width[n] * 4);
    } else {
        put('-');
    }
    put('\n');
}

static void cmd_encoders(void) {
    cli();
    int32_t l = enc_left, r = enc_right;
    sei();
    put('E');
    putl(l);
    put(' ');
    putl(r);
    put('\n');
}

static void cmd_adc(void) {
    ADMUX = (1 << REFS0); /* AVcc reference, channel 0 */
    ADCSRB = 0;
    ADCSRA = (1 << ADEN) | (1 << ADSC) | 7;
    while (ADCSRA & (1 << ADSC)) {
    }
    put('A');
    putl(ADC);
    put('\n');
}

static void cmd_gps(void) {
    uint8_t head = rx1_head;
    uint8_t n = (uint8_t)(head - rx1_tail);
    put('G');
    putl(n);
    put(':');
    while (rx1_tail != head) {
        put(rx1[rx1_tail]);
        rx1_tail++;
    }
}

static void set_side(uint8_t right, int8_t v) {
    uint16_t duty = (uint16_t)((int32_t)abs(v) * 799 / 100);
    uint8_t fwd = right ? (1 << 2) : (1 << 0), rev = right ? (1 << 3) : (1 << 1);
    PORTA = (uint8_t)((PORTA & ~(fwd | rev)) | (v > 0 ? fwd : 0) | (v < 0 ? rev : 0));
    PORTE |= (1 << 3); /* a write to port E, which must not disturb the encoder lines */
    if (right)
        OCR4B = duty;
    else
        OCR4A = duty;
}

static void setup(void) {
    /* UART0 115200 and UART1 38400, both double speed, 8N1. */
    UCSR0A = (1 << U2X0);
    UBRR0 = 16;
    UCSR0B = (1 << RXEN0) | (1 << TXEN0) | (1 << RXCIE0);
    UCSR0C = (1 << UCSZ01) | (1 << UCSZ00);
    UCSR1A = (1 << U2X1);
    UBRR1 = 51;
    UCSR1B = (1 << RXEN1) | (1 << RXCIE1);
    UCSR1C = (1 << UCSZ11) | (1 << UCSZ10);
    /* TWI at 400 kHz. */
    TWSR = 0;
    TWBR = 12;
    /* Sonar triggers out (pins 30-37: PORTC), echoes in (PK0-PK7, PCINT16-23). */
    DDRC = 0xFF;
    PORTC = 0;
    DDRK = 0;
    PCMSK2 = 0xFF;
    PCICR |= (1 << PCIE2);
    /* Encoders: INT4/INT5 on the rising edge; all four lines inputs with pull-ups. */
    DDRE &= (uint8_t)~((1 << 4) | (1 << 5));
    PORTE |= (1 << 4) | (1 << 5);
    EICRB = (1 << ISC41) | (1 << ISC40) | (1 << ISC51) | (1 << ISC50);
    EIMSK = (1 << INT4) | (1 << INT5);
    /* H-bridge direction pins 22-25 (PA0-PA3); encoder B lines PA4/PA5 pulled up. */
    DDRA = 0x0F;
    PORTA = (1 << 4) | (1 << 5);
    /* Timer 4: fast PWM, top ICR4 = 799 (20 kHz), OC4A/OC4B on pins 6/7 (PH3/PH4). */
    DDRH |= (1 << 3) | (1 << 4);
    ICR4 = 799;
    OCR4A = 0;
    OCR4B = 0;
    TCCR4A = (1 << COM4A1) | (1 << COM4B1) | (1 << WGM41);
    TCCR4B = (1 << WGM43) | (1 << WGM42) | (1 << CS40);
    /* Timer 1: fast PWM, top ICR1 = 39999 at 2 MHz (50 Hz), OC1A/OC1B pins 11/12. */
    DDRB |= (1 << 5) | (1 << 6);
    ICR1 = 39999;
    OCR1A = 3000;
    OCR1B = 3000;
    TCCR1A = (1 << COM1A1) | (1 << COM1B1) | (1 << WGM11);
    TCCR1B = (1 << WGM13) | (1 << WGM12) | (1 << CS11);
    /* Timer 5: free running at 250 kHz for echo timing. */
    TCCR5A = 0;
    TCCR5B = (1 << CS51) | (1 << CS50);
    sei();
}

int main(void) {
    MCUSR = 0;
    wdt_disable();
    setup();
    puts0("ready\n");
    for (;;) {
        int c = get();
        int v;
        switch (c) {
        case 'X':
            if ((v = get()) >= 0) {
                put('X');
                put((uint8_t)v);
            }
            break;
        case 'I': cmd_imu(); break;
        case 'M': cmd_mag(); break;
        case 'P':
            if ((v = get()) >= 0) cmd_ping((uint8_t)v);
            break;
        case 'E': cmd_encoders(); break;
        case 'A': cmd_adc(); break;
        case 'G': cmd_gps(); break;
        case 'L':
        case 'R':
            if ((v = get()) >= 0) set_side(c == 'R', (int8_t)v);
            break;
        case 'S':
            if ((v = get()) >= 0) OCR1A = (uint16_t)(3000 + 10 * (int8_t)v);
            break;
        case 'T':
            if ((v = get()) >= 0) OCR1B = (uint16_t)(3000 + 10 * (int8_t)v);
            break;
        case 'W':
            wdt_enable(WDTO_250MS);
            for (;;) {
            }
        default: break;
        }
    }
}
