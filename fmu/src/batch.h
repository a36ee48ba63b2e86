/*
 * The batch step of the ScorpioPlant FMU: one C call steps N FMI instances by one
 * communication step (docs/model.md, "Batch step"). It is an extra entry point beside
 * the FMI 2.0 / 3.0 interface, which it does not change: the instances are the real FMI
 * instances (fmi2Instantiate / fmi3InstantiateCoSimulation), each with its own
 * parameters, seed and noise generator.
 *
 * batch.c holds the loop, written once on the shared instance layer (instance.h) that
 * both glue files (fmi2.c, fmi3.c) map their FMI functions onto.
 */
#ifndef SCORPIO_BATCH_H
#define SCORPIO_BATCH_H

#include <stddef.h>
#include <stdint.h>

#include "model.h"

/* The build hides every symbol (-fvisibility=hidden); the FMI headers export the FMI
 * functions, this exports the batch entry point. */
#if defined(_WIN32)
#define SCORPIO_EXPORT __declspec(dllexport)
#elif defined(__GNUC__)
#define SCORPIO_EXPORT __attribute__((visibility("default")))
#else
#define SCORPIO_EXPORT
#endif

/* Per-instance status of scorpio_batch_step: the FMI status codes (fmi2Status and
 * fmi3Status agree on OK and Error), and "skipped" for an inactive instance. */
#define SCORPIO_BATCH_OK 0
#define SCORPIO_BATCH_ERROR 3
#define SCORPIO_BATCH_SKIPPED (-1)

/*
 * Step instances[k] for every k < n with active[k] != 0 (active NULL: all) from the
 * communication point t over h seconds, exactly as fmi2DoStep / fmi3DoStep would:
 *
 *   1. set the n_in inputs in_vr[] to inputs[k * n_in + j] (Boolean inputs: nonzero is
 *      true), each value checked as fmi2SetReal / fmi3SetFloat64 check it;
 *   2. integrate (sm_do_step);
 *   3. read the n_out variables out_vr[] into outputs[k * n_out + j] (as double).
 *
 * status[k] is SCORPIO_BATCH_OK, SCORPIO_BATCH_SKIPPED (inactive: not touched, its
 * outputs row not written) or SCORPIO_BATCH_ERROR. An instance that is not in step mode
 * is refused and keeps its FMI state. An instance whose input is rejected or whose step
 * fails is left at its last communication point (no input stored), logs the reason
 * through its FMI logger and enters the FMI error state (only fmi2SetFMUstate /
 * fmi3SetFMUState, reset, free and getters are allowed afterwards); its
 * outputs row is not written; the other instances go on.
 *
 * Arguments that are wrong for every instance (a NULL array, a value reference that is
 * not an input, or not a variable) refuse the whole call before any instance is touched:
 * every status is SCORPIO_BATCH_ERROR and the reason is logged to every instance, whose
 * FMI state does not change.
 *
 * The instances must come from this shared library, each at most once in the array.
 * Returns SCORPIO_BATCH_OK if every active instance stepped, else SCORPIO_BATCH_ERROR.
 */
SCORPIO_EXPORT int scorpio_batch_step(void *const instances[], size_t n, double t, double h,
                                      const unsigned in_vr[], size_t n_in,
                                      const double inputs[], const unsigned out_vr[],
                                      size_t n_out, double outputs[], const int8_t active[],
                                      int status[]);

#endif
