/*
 * hd_double.c - a test double of the OpenHaptics HD API (libHD.so).
 *
 * Exports the HD symbols the binding uses, with the types and constant
 * values of the 3.00.66 headers (see shared/docs/OPENHAPTICS.md): a
 * simulated stylus in HD units (mm, mm/s, column-major 4x4 transform), a
 * 1 kHz scheduler thread calling the scheduled callbacks, an error stack
 * drained by hdGetError, and extra test-only functions (prefix hdDouble)
 * to set the stylus pose, inspect the forces set, and inject faults:
 *
 *   hdDoubleInjectInitFailure(code)     hdInitDevice fails with `code`
 *   hdDoubleInjectFaultAfterTicks(n)    HD_DEVICE_FAULT pushed after n ticks
 *   hdDoubleSetCalibration(status)      hdCheckCalibration result
 *   forces above HD_NOMINAL_MAX_FORCE   push HD_EXCEEDED_MAX_FORCE
 *   hdDoubleSetPoseRamp(step, n)        the stylus moves by `step` on each of n ticks
 *
 * Build: gcc -shared -fPIC -pthread -O2 -o libhd_double.so hd_double.c -lm
 */
#include <math.h>
#include <pthread.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

typedef unsigned int HHD;
typedef unsigned int HDenum;
typedef unsigned int HDerror;
typedef unsigned int HDuint;
typedef unsigned int HDCallbackCode;
typedef unsigned int HDWaitCode;
typedef unsigned char HDboolean;
typedef int HDint;
typedef long HDlong;
typedef float HDfloat;
typedef double HDdouble;
typedef unsigned long HDulong;
typedef const char *HDstring;
typedef unsigned long HDSchedulerHandle;
typedef struct {
    HDerror errorCode;
    int internalErrorCode;
    HHD hHD;
} HDErrorInfo;
typedef HDCallbackCode (*HDSchedulerCallback)(void *pUserData);

/* errors */
#define HD_SUCCESS 0x0000
#define HD_INVALID_ENUM 0x0100
#define HD_INVALID_VALUE 0x0101
#define HD_INVALID_OPERATION 0x0102
#define HD_INVALID_INPUT_TYPE 0x0103
#define HD_BAD_HANDLE 0x0104
#define HD_WARM_MOTORS 0x0200
#define HD_EXCEEDED_MAX_FORCE 0x0201
#define HD_EXCEEDED_MAX_FORCE_IMPULSE 0x0202
#define HD_EXCEEDED_MAX_VELOCITY 0x0203
#define HD_FORCE_ERROR 0x0204
#define HD_DEVICE_FAULT 0x0300
#define HD_DEVICE_ALREADY_INITIATED 0x0301
#define HD_COMM_ERROR 0x0302
#define HD_COMM_CONFIG_ERROR 0x0303
#define HD_TIMER_ERROR 0x0304
#define HD_ILLEGAL_BEGIN 0x0400
#define HD_ILLEGAL_END 0x0401
#define HD_FRAME_ERROR 0x0402
#define HD_INVALID_PRIORITY 0x0500
#define HD_SCHEDULER_FULL 0x0501
#define HD_INVALID_LICENSE 0x0600
/* state */
#define HD_CURRENT_BUTTONS 0x2000
#define HD_CURRENT_SAFETY_SWITCH 0x2001
#define HD_CURRENT_INKWELL_SWITCH 0x2002
#define HD_CURRENT_POSITION 0x2050
#define HD_CURRENT_VELOCITY 0x2051
#define HD_CURRENT_TRANSFORM 0x2052
#define HD_LAST_BUTTONS (HD_CURRENT_BUTTONS + 0x200)
#define HD_LAST_POSITION (HD_CURRENT_POSITION + 0x200)
#define HD_LAST_VELOCITY (HD_CURRENT_VELOCITY + 0x200)
#define HD_LAST_TRANSFORM (HD_CURRENT_TRANSFORM + 0x200)
/* identity */
#define HD_VERSION 0x2500
#define HD_DEVICE_MODEL_TYPE 0x2501
#define HD_DEVICE_DRIVER_VERSION 0x2502
#define HD_DEVICE_VENDOR 0x2503
#define HD_DEVICE_SERIAL_NUMBER 0x2504
#define HD_MAX_WORKSPACE_DIMENSIONS 0x2550
#define HD_USABLE_WORKSPACE_DIMENSIONS 0x2551
#define HD_INPUT_DOF 0x2553
#define HD_OUTPUT_DOF 0x2554
#define HD_CALIBRATION_STYLE 0x2555
/* forces */
#define HD_UPDATE_RATE 0x2600
#define HD_INSTANTANEOUS_UPDATE_RATE 0x2601
#define HD_NOMINAL_MAX_STIFFNESS 0x2602
#define HD_NOMINAL_MAX_FORCE 0x2603
#define HD_NOMINAL_MAX_CONTINUOUS_FORCE 0x2604
#define HD_NOMINAL_MAX_DAMPING 0x2609
#define HD_CURRENT_FORCE 0x2700
#define HD_LAST_FORCE 0x2800
/* enable caps */
#define HD_FORCE_OUTPUT 0x4000
#define HD_MAX_FORCE_CLAMPING 0x4001
#define HD_FORCE_RAMPING 0x4002
#define HD_SOFTWARE_FORCE_LIMIT 0x4003
#define HD_ONE_FRAME_LIMIT 0x4004
/* misc */
#define HD_CALLBACK_DONE 0
#define HD_CALLBACK_CONTINUE 1
#define HD_WAIT_CHECK_STATUS 0
#define HD_WAIT_INFINITE 1
#define HD_MAX_SCHEDULER_PRIORITY 65535
#define HD_MIN_SCHEDULER_PRIORITY 0
#define HD_CALIBRATION_OK 0x5000
#define HD_CALIBRATION_NEEDS_UPDATE 0x5001
#define HD_CALIBRATION_NEEDS_MANUAL_INPUT 0x5002
#define HD_CALIBRATION_ENCODER_RESET (1 << 0)
#define HD_CALIBRATION_AUTO (1 << 1)
#define HD_CALIBRATION_INKWELL (1 << 2)
#define HD_INVALID_HANDLE 0xFFFFFFFFu

#define EXPORT __attribute__((visibility("default")))
#define MAX_ERRORS 64
#define MAX_CALLBACKS 32
/* Handles above 2^32, so a binding that truncates HDSchedulerHandle to 32 bits breaks. */
#define HANDLE_BASE 0x100000000ul

typedef struct {
    HDSchedulerCallback cb;
    void *data;
    HDuint priority;
    HDSchedulerHandle handle;
    int active;
    int synchronous;
    int done;
} Callback;

static pthread_mutex_t g_lock;          /* recursive: callbacks call back into the API */
static pthread_cond_t g_cond = PTHREAD_COND_INITIALIZER;
static pthread_once_t g_once = PTHREAD_ONCE_INIT;

static struct {
    /* device */
    int initialized;
    int disabled;
    HDerror init_failure;
    HDenum calibration;
    int calibration_updates;
    HDenum last_calibration_style;
    int force_output;
    int max_force_clamping;
    int in_frame;
    int frames;
    /* stylus (device frame, HD units) */
    double position_mm[3];
    double velocity_mm_s[3];
    double transform[16];
    int buttons;
    /* nominal data */
    double max_force_n;
    double max_continuous_force_n;
    double max_damping_n_s_per_mm;
    double max_stiffness_n_per_mm;
    double workspace_mm[6];
    char model[64];
    /* forces */
    double force[3];           /* last set through hdSetDoublev */
    double max_force_set;      /* largest |force| ever set */
    long force_sets;
    long nonzero_after_fault;
    /* faults */
    long fault_after_ticks;    /* < 0: never */
    int faulted;
    /* scripted motion: the scheduler moves the stylus by ramp_step_mm on each of the next
     * ramp_ticks ticks, before the callbacks run (a step per tick however loaded the host) */
    double ramp_step_mm[3];
    long ramp_ticks;
    /* errors */
    HDErrorInfo errors[MAX_ERRORS];
    int error_count;
    /* scheduler */
    pthread_t thread;
    int running;
    int stop;
    HDulong rate_hz;
    long ticks;
    Callback callbacks[MAX_CALLBACKS];
    unsigned long next_handle;
    double start_time;
    double timestamp;
} g;

static void init_lock(void) {
    pthread_mutexattr_t a;
    pthread_mutexattr_init(&a);
    pthread_mutexattr_settype(&a, PTHREAD_MUTEX_RECURSIVE);
    pthread_mutex_init(&g_lock, &a);
}

static void lock(void) {
    pthread_once(&g_once, init_lock);
    pthread_mutex_lock(&g_lock);
}

static void unlock(void) { pthread_mutex_unlock(&g_lock); }

static double now_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static void push_error(HDerror code, int internal) {
    if (g.error_count < MAX_ERRORS) {
        g.errors[g.error_count].errorCode = code;
        g.errors[g.error_count].internalErrorCode = internal;
        g.errors[g.error_count].hHD = 0;
        g.error_count++;
    }
}

static void set_identity_pose(void) {
    memset(g.transform, 0, sizeof g.transform);
    g.transform[0] = g.transform[5] = g.transform[10] = g.transform[15] = 1.0;
    memset(g.position_mm, 0, sizeof g.position_mm);
    memset(g.velocity_mm_s, 0, sizeof g.velocity_mm_s);
}

/* ---- test-only API -------------------------------------------------------------- */

/* Back to a fresh, uninitialised Touch-like device. Stops the scheduler first. */
EXPORT void hdStopScheduler(void);
EXPORT void hdDoubleReset(void) {
    hdStopScheduler();
    lock();
    memset(&g.initialized, 0, (char *)&g.thread - (char *)&g.initialized);
    g.calibration = HD_CALIBRATION_OK;
    g.max_force_clamping = 1;
    g.max_force_n = 3.3;
    g.max_continuous_force_n = 0.88;
    g.max_damping_n_s_per_mm = 0.004;
    g.max_stiffness_n_per_mm = 0.4;
    {
        double ws[6] = {-80.0, -60.0, -35.0, 80.0, 60.0, 35.0};
        memcpy(g.workspace_mm, ws, sizeof ws);
    }
    snprintf(g.model, sizeof g.model, "%s", "Touch (hd_double)");
    g.fault_after_ticks = -1;
    g.rate_hz = 1000;
    g.ticks = 0;
    g.next_handle = 0;
    memset(g.callbacks, 0, sizeof g.callbacks);
    set_identity_pose();
    unlock();
}

/* Stylus pose: position [mm] (device frame) and rotation, row-major R[3*i+j] = R(i,j);
 * stored column-major like the real HD_CURRENT_TRANSFORM. */
EXPORT void hdDoubleSetPose(const double *position_mm, const double *rotation_row_major) {
    lock();
    for (int i = 0; i < 3; i++) {
        g.position_mm[i] = position_mm[i];
        for (int j = 0; j < 3; j++) g.transform[4 * j + i] = rotation_row_major[3 * i + j];
        g.transform[12 + i] = position_mm[i];
        g.transform[4 * i + 3] = 0.0;
    }
    g.transform[15] = 1.0;
    unlock();
}

/* Move the stylus by step_mm [mm] (device frame) on each of the next `ticks` scheduler
 * ticks, before that tick's callbacks (0 ticks: stop). The rotation is kept. */
EXPORT void hdDoubleSetPoseRamp(const double *step_mm, long ticks) {
    lock();
    memcpy(g.ramp_step_mm, step_mm, sizeof g.ramp_step_mm);
    g.ramp_ticks = ticks > 0 ? ticks : 0;
    unlock();
}

/* Ticks of the scripted motion still to run. */
EXPORT long hdDoubleRampTicksLeft(void) { return g.ramp_ticks; }

EXPORT void hdDoubleSetVelocity(const double *velocity_mm_s) {
    lock();
    memcpy(g.velocity_mm_s, velocity_mm_s, sizeof g.velocity_mm_s);
    unlock();
}

EXPORT void hdDoubleSetButtons(int buttons) { lock(); g.buttons = buttons; unlock(); }

EXPORT void hdDoubleSetNominal(double max_force_n, double max_continuous_force_n,
                               double damping_n_s_per_mm, double stiffness_n_per_mm) {
    lock();
    g.max_force_n = max_force_n;
    g.max_continuous_force_n = max_continuous_force_n;
    g.max_damping_n_s_per_mm = damping_n_s_per_mm;
    g.max_stiffness_n_per_mm = stiffness_n_per_mm;
    unlock();
}

EXPORT void hdDoubleSetModel(const char *model) {
    lock(); snprintf(g.model, sizeof g.model, "%s", model); unlock();
}

EXPORT void hdDoubleInjectInitFailure(HDerror code) { lock(); g.init_failure = code; unlock(); }
EXPORT void hdDoubleInjectFaultAfterTicks(long ticks) { lock(); g.fault_after_ticks = ticks; unlock(); }
EXPORT void hdDoubleSetCalibration(HDenum status) { lock(); g.calibration = status; unlock(); }
EXPORT int hdDoubleCalibrationUpdates(void) { return g.calibration_updates; }
EXPORT HDenum hdDoubleLastCalibrationStyle(void) { return g.last_calibration_style; }

EXPORT void hdDoubleGetForce(double *out) { lock(); memcpy(out, g.force, sizeof g.force); unlock(); }
EXPORT double hdDoubleMaxForceSet(void) { return g.max_force_set; }
EXPORT long hdDoubleForceSets(void) { return g.force_sets; }
EXPORT long hdDoubleNonzeroForcesAfterFault(void) { return g.nonzero_after_fault; }
EXPORT long hdDoubleTicks(void) { return g.ticks; }
EXPORT long hdDoubleFrames(void) { return g.frames; }
EXPORT int hdDoubleSchedulerRunning(void) { return g.running; }
EXPORT int hdDoubleForceOutputEnabled(void) { return g.force_output; }
EXPORT int hdDoubleInitialized(void) { return g.initialized && !g.disabled; }
EXPORT int hdDoubleFaulted(void) { return g.faulted; }
EXPORT int hdDoubleActiveCallbacks(void) {
    int n = 0;
    lock();
    for (int i = 0; i < MAX_CALLBACKS; i++) n += g.callbacks[i].active;
    unlock();
    return n;
}

/* ---- device --------------------------------------------------------------------- */

EXPORT HHD hdInitDevice(HDstring name) {
    (void)name;
    lock();
    if (g.init_failure != HD_SUCCESS) {
        push_error(g.init_failure, 1);
        unlock();
        return HD_INVALID_HANDLE;
    }
    if (g.initialized && !g.disabled) {
        push_error(HD_DEVICE_ALREADY_INITIATED, 0);
        unlock();
        return HD_INVALID_HANDLE;
    }
    g.initialized = 1;
    g.disabled = 0;
    unlock();
    return 0;
}

static int check_device(void) {
    if (!g.initialized || g.disabled) {
        push_error(HD_BAD_HANDLE, 0);
        return 0;
    }
    return 1;
}

EXPORT void hdMakeCurrentDevice(HHD h) { lock(); if (h != 0) push_error(HD_BAD_HANDLE, 0); unlock(); }
EXPORT HHD hdGetCurrentDevice(void) { return (g.initialized && !g.disabled) ? 0 : HD_INVALID_HANDLE; }

EXPORT void hdDisableDevice(HHD h) {
    (void)h;
    lock();
    g.disabled = 1;
    g.force_output = 0;
    g.force[0] = g.force[1] = g.force[2] = 0.0;
    unlock();
}

EXPORT void hdBeginFrame(HHD h) {
    (void)h;
    lock();
    if (check_device()) {
        if (g.in_frame) push_error(HD_ILLEGAL_BEGIN, 0);
        g.in_frame = 1;
    }
    unlock();
}

EXPORT void hdEndFrame(HHD h) {
    (void)h;
    lock();
    if (check_device()) {
        if (!g.in_frame) push_error(HD_ILLEGAL_END, 0);
        g.in_frame = 0;
        g.frames++;
    }
    unlock();
}

/* ---- errors --------------------------------------------------------------------- */

EXPORT HDErrorInfo hdGetError(void) {
    HDErrorInfo e = {HD_SUCCESS, 0, 0};
    lock();
    if (g.error_count > 0) e = g.errors[--g.error_count];   /* newest first */
    unlock();
    return e;
}

EXPORT HDstring hdGetErrorString(HDerror code) {
    switch (code) {
    case HD_SUCCESS: return "success";
    case HD_DEVICE_FAULT: return "device fault (hd_double)";
    case HD_EXCEEDED_MAX_FORCE: return "exceeded max force (hd_double)";
    case HD_COMM_ERROR: return "communication error (hd_double)";
    default: return "error (hd_double)";
    }
}

/* ---- capabilities ----------------------------------------------------------------- */

EXPORT void hdEnable(HDenum cap) {
    lock();
    if (check_device()) {
        if (cap == HD_FORCE_OUTPUT) g.force_output = 1;
        else if (cap == HD_MAX_FORCE_CLAMPING) g.max_force_clamping = 1;
        else if (cap != HD_FORCE_RAMPING && cap != HD_SOFTWARE_FORCE_LIMIT && cap != HD_ONE_FRAME_LIMIT)
            push_error(HD_INVALID_ENUM, 0);
    }
    unlock();
}

EXPORT void hdDisable(HDenum cap) {
    lock();
    if (check_device()) {
        if (cap == HD_FORCE_OUTPUT) g.force_output = 0;
        else if (cap == HD_MAX_FORCE_CLAMPING) g.max_force_clamping = 0;
        else if (cap != HD_FORCE_RAMPING && cap != HD_SOFTWARE_FORCE_LIMIT && cap != HD_ONE_FRAME_LIMIT)
            push_error(HD_INVALID_ENUM, 0);
    }
    unlock();
}

EXPORT HDboolean hdIsEnabled(HDenum cap) {
    HDboolean r = 0;
    lock();
    if (cap == HD_FORCE_OUTPUT) r = (HDboolean)g.force_output;
    else if (cap == HD_MAX_FORCE_CLAMPING) r = (HDboolean)g.max_force_clamping;
    unlock();
    return r;
}

/* ---- state ---------------------------------------------------------------------- */

EXPORT void hdGetDoublev(HDenum pname, HDdouble *p) {
    lock();
    if (!check_device()) { unlock(); return; }
    switch (pname) {
    case HD_CURRENT_POSITION: case HD_LAST_POSITION: memcpy(p, g.position_mm, 3 * sizeof(double)); break;
    case HD_CURRENT_VELOCITY: case HD_LAST_VELOCITY: memcpy(p, g.velocity_mm_s, 3 * sizeof(double)); break;
    case HD_CURRENT_TRANSFORM: case HD_LAST_TRANSFORM: memcpy(p, g.transform, 16 * sizeof(double)); break;
    case HD_CURRENT_FORCE: case HD_LAST_FORCE: memcpy(p, g.force, 3 * sizeof(double)); break;
    case HD_NOMINAL_MAX_FORCE: *p = g.max_force_n; break;
    case HD_NOMINAL_MAX_CONTINUOUS_FORCE: *p = g.max_continuous_force_n; break;
    case HD_NOMINAL_MAX_DAMPING: *p = g.max_damping_n_s_per_mm; break;
    case HD_NOMINAL_MAX_STIFFNESS: *p = g.max_stiffness_n_per_mm; break;
    case HD_MAX_WORKSPACE_DIMENSIONS: case HD_USABLE_WORKSPACE_DIMENSIONS:
        memcpy(p, g.workspace_mm, 6 * sizeof(double)); break;
    case HD_INSTANTANEOUS_UPDATE_RATE: *p = (double)g.rate_hz; break;
    default: push_error(HD_INVALID_ENUM, 0);
    }
    unlock();
}

EXPORT void hdGetIntegerv(HDenum pname, HDint *p) {
    lock();
    if (!check_device()) { unlock(); return; }
    switch (pname) {
    case HD_CURRENT_BUTTONS: case HD_LAST_BUTTONS: *p = g.buttons; break;
    case HD_UPDATE_RATE: *p = (HDint)g.rate_hz; break;
    case HD_INPUT_DOF: *p = 6; break;
    case HD_OUTPUT_DOF: *p = 3; break;
    case HD_CALIBRATION_STYLE: *p = HD_CALIBRATION_INKWELL; break;
    default: push_error(HD_INVALID_ENUM, 0);
    }
    unlock();
}

EXPORT void hdGetBooleanv(HDenum pname, HDboolean *p) {
    lock();
    if (!check_device()) { unlock(); return; }
    switch (pname) {
    case HD_CURRENT_SAFETY_SWITCH: *p = 1; break;
    case HD_CURRENT_INKWELL_SWITCH: *p = 0; break;
    default: push_error(HD_INVALID_ENUM, 0);
    }
    unlock();
}

EXPORT HDstring hdGetString(HDenum pname) {
    HDstring s = NULL;
    lock();
    if (!check_device()) { unlock(); return NULL; }
    switch (pname) {
    case HD_DEVICE_MODEL_TYPE: s = g.model; break;
    case HD_DEVICE_VENDOR: s = "hd_double"; break;
    case HD_DEVICE_DRIVER_VERSION: case HD_VERSION: s = "3.00.66 (hd_double)"; break;
    case HD_DEVICE_SERIAL_NUMBER: s = "00000"; break;
    default: push_error(HD_INVALID_ENUM, 0);
    }
    unlock();
    return s;
}

EXPORT void hdSetDoublev(HDenum pname, const HDdouble *p) {
    lock();
    if (!check_device()) { unlock(); return; }
    if (pname != HD_CURRENT_FORCE) {
        push_error(HD_INVALID_ENUM, 0);
        unlock();
        return;
    }
    double f[3] = {p[0], p[1], p[2]};
    double n = sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2]);
    if (!isfinite(n)) {
        push_error(HD_INVALID_VALUE, 0);
        unlock();
        return;
    }
    if (n > g.max_force_set) g.max_force_set = n;
    if (n > g.max_force_n) {
        push_error(HD_EXCEEDED_MAX_FORCE, 0);
        if (g.max_force_clamping)
            for (int i = 0; i < 3; i++) f[i] *= g.max_force_n / n;
    }
    if (g.faulted && n > 0.0) g.nonzero_after_fault++;
    memcpy(g.force, f, sizeof f);
    g.force_sets++;
    unlock();
}

/* ---- calibration ------------------------------------------------------------------ */

EXPORT HDenum hdCheckCalibration(void) { return g.calibration; }

EXPORT void hdUpdateCalibration(HDenum style) {
    lock();
    g.last_calibration_style = style;
    g.calibration_updates++;
    if (g.calibration == HD_CALIBRATION_NEEDS_UPDATE) g.calibration = HD_CALIBRATION_OK;
    unlock();
}

/* ---- scheduler -------------------------------------------------------------------- */

static void run_callbacks(void) {
    /* Highest priority first, as the real scheduler does. */
    int order[MAX_CALLBACKS], n = 0;
    for (int i = 0; i < MAX_CALLBACKS; i++)
        if (g.callbacks[i].active) order[n++] = i;
    for (int a = 1; a < n; a++)
        for (int b = a; b > 0 && g.callbacks[order[b]].priority > g.callbacks[order[b - 1]].priority; b--) {
            int t = order[b]; order[b] = order[b - 1]; order[b - 1] = t;
        }
    for (int k = 0; k < n; k++) {
        Callback *c = &g.callbacks[order[k]];
        if (!c->active) continue;   /* unscheduled by an earlier callback this tick */
        HDCallbackCode r = c->cb(c->data);
        if (r == HD_CALLBACK_DONE && c->active) {
            c->active = 0;
            c->done = 1;
            pthread_cond_broadcast(&g_cond);
        }
    }
}

static void *scheduler_main(void *arg) {
    (void)arg;
    struct timespec next;
    clock_gettime(CLOCK_MONOTONIC, &next);
    lock();
    long period_ns = 1000000000L / (long)(g.rate_hz ? g.rate_hz : 1000);
    unlock();
    for (;;) {
        next.tv_nsec += period_ns;
        while (next.tv_nsec >= 1000000000L) { next.tv_nsec -= 1000000000L; next.tv_sec++; }
        clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &next, NULL);
        lock();
        if (g.stop) { unlock(); break; }
        g.ticks++;
        g.timestamp = now_s() - g.start_time;
        if (g.ramp_ticks > 0) {
            for (int i = 0; i < 3; i++) {
                g.position_mm[i] += g.ramp_step_mm[i];
                g.transform[12 + i] = g.position_mm[i];
            }
            g.ramp_ticks--;
        }
        if (g.fault_after_ticks >= 0 && g.ticks >= g.fault_after_ticks && !g.faulted) {
            g.faulted = 1;
            push_error(HD_DEVICE_FAULT, 7);
        }
        /* The lock is recursive and held while callbacks run, so hdUnschedule from another
         * thread waits for the running callback to return (as the real scheduler does). */
        run_callbacks();
        unlock();
    }
    return NULL;
}

EXPORT void hdStartScheduler(void) {
    lock();
    if (!g.running) {
        g.stop = 0;
        g.start_time = now_s();
        if (pthread_create(&g.thread, NULL, scheduler_main, NULL) == 0) g.running = 1;
        else push_error(HD_TIMER_ERROR, 0);
    }
    unlock();
}

EXPORT void hdStopScheduler(void) {
    lock();
    int was_running = g.running;
    g.stop = 1;
    unlock();
    if (was_running) {
        pthread_join(g.thread, NULL);
        lock();
        g.running = 0;
        /* Wake any hdScheduleSynchronous waiter: its callback will never run now. */
        for (int i = 0; i < MAX_CALLBACKS; i++)
            if (g.callbacks[i].active && g.callbacks[i].synchronous) {
                g.callbacks[i].active = 0;
                g.callbacks[i].done = 1;
            }
        pthread_cond_broadcast(&g_cond);
        unlock();
    }
}

EXPORT void hdSetSchedulerRate(HDulong rate) {
    lock();
    if (rate == 0 || rate > 2000) push_error(HD_INVALID_VALUE, 0);
    else g.rate_hz = rate;
    unlock();
}

EXPORT HDdouble hdGetSchedulerTimeStamp(void) { return g.timestamp; }

static int add_callback(HDSchedulerCallback cb, void *data, HDuint priority, int synchronous) {
    if (priority > HD_MAX_SCHEDULER_PRIORITY) { push_error(HD_INVALID_PRIORITY, 0); return -1; }
    for (int i = 0; i < MAX_CALLBACKS; i++)
        if (!g.callbacks[i].active && (g.callbacks[i].done || g.callbacks[i].handle == 0)) {
            Callback *c = &g.callbacks[i];
            c->cb = cb; c->data = data; c->priority = priority;
            c->handle = HANDLE_BASE + (++g.next_handle);
            c->active = 1; c->synchronous = synchronous; c->done = 0;
            return i;
        }
    push_error(HD_SCHEDULER_FULL, 0);
    return -1;
}

EXPORT HDSchedulerHandle hdScheduleAsynchronous(HDSchedulerCallback cb, void *data, HDuint priority) {
    lock();
    int i = add_callback(cb, data, priority, 0);
    HDSchedulerHandle h = i < 0 ? 0 : g.callbacks[i].handle;
    unlock();
    return h;
}

EXPORT void hdScheduleSynchronous(HDSchedulerCallback cb, void *data, HDuint priority) {
    lock();
    if (!g.running) {
        /* No scheduler thread: run it here until it is done (bounded). */
        for (int n = 0; n < 100000 && cb(data) == HD_CALLBACK_CONTINUE; n++) {}
        unlock();
        return;
    }
    int i = add_callback(cb, data, priority, 1);
    if (i >= 0) {
        HDSchedulerHandle h = g.callbacks[i].handle;
        while (g.callbacks[i].handle == h && !g.callbacks[i].done && g.running)
            pthread_cond_wait(&g_cond, &g_lock);
    }
    unlock();
}

static Callback *find(HDSchedulerHandle h) {
    for (int i = 0; i < MAX_CALLBACKS; i++)
        if (g.callbacks[i].handle == h && h != 0) return &g.callbacks[i];
    return NULL;
}

EXPORT void hdUnschedule(HDSchedulerHandle h) {
    lock();
    Callback *c = find(h);
    if (!c) push_error(HD_INVALID_VALUE, 0);
    else if (c->active) { c->active = 0; c->done = 1; pthread_cond_broadcast(&g_cond); }
    unlock();
}

EXPORT HDboolean hdWaitForCompletion(HDSchedulerHandle h, HDWaitCode code) {
    lock();
    Callback *c = find(h);
    if (!c) { push_error(HD_INVALID_VALUE, 0); unlock(); return 0; }
    if (code == HD_WAIT_INFINITE)
        while (c->active && g.running) pthread_cond_wait(&g_cond, &g_lock);
    HDboolean active = (HDboolean)c->active;
    unlock();
    return active;   /* true while the callback is still scheduled */
}

/* Faults can also be injected through the environment, for a library loaded in a child
 * process: HD_DOUBLE_INIT_FAILURE=<code>, HD_DOUBLE_FAULT_AFTER_TICKS=<n>,
 * HD_DOUBLE_CALIBRATION=<status>, HD_DOUBLE_POSITION_MM=<x,y,z>. */
__attribute__((constructor)) static void hd_double_load(void) {
    hdDoubleReset();
    const char *v;
    if ((v = getenv("HD_DOUBLE_INIT_FAILURE")) && *v) g.init_failure = (HDerror)strtoul(v, NULL, 0);
    if ((v = getenv("HD_DOUBLE_FAULT_AFTER_TICKS")) && *v) g.fault_after_ticks = strtol(v, NULL, 0);
    if ((v = getenv("HD_DOUBLE_CALIBRATION")) && *v) g.calibration = (HDenum)strtoul(v, NULL, 0);
    if ((v = getenv("HD_DOUBLE_POSITION_MM")) && *v) {
        double p[3] = {0.0, 0.0, 0.0};
        double r[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1};
        if (sscanf(v, "%lf,%lf,%lf", &p[0], &p[1], &p[2]) == 3) hdDoubleSetPose(p, r);
    }
}
