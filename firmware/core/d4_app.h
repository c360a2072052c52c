/* The portable firmware glue (core/d4_app.c). */
#ifndef D4_APP_H
#define D4_APP_H

#include "d4_core.h"

int d4_app_init(void);    /* outputs safe, core initialised from board_config(); 0 on success */
void d4_app_poll(void);   /* main loop: received bytes -> core -> replies */
void d4_app_tick(void);   /* 1 kHz timer interrupt */
d4_core_t *d4_app_core(void);

#endif
