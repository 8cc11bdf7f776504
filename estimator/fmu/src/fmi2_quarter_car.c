/* FMI 2.0 Model Exchange wrapper of the quarter car (quarter_car.c). One instance = one corner.
 * No events, no discrete states: the FMU is a pure right-hand side, as the Kalman filter of the
 * paper (section 4) uses it. fmu_build.h (MODEL_GUID, QC_STATE_ORDER) is written by
 * estimator/fmu/build.py. */
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "fmu_build.h"
#include "quarter_car.h"

/* the FMU's continuous state k is the model's state ORDER[k] (x_b=0 ... x_g=4) */
static const int ORDER[QC_NX] = QC_STATE_ORDER;

typedef enum { M_INSTANTIATED, M_INIT, M_EVENT, M_CONTINUOUS, M_TERMINATED } Mode;

typedef struct {
    QcData d;
    Mode mode;
    double time;
    fmi2Boolean logging;
    fmi2CallbackFunctions cb;
    char name[64];
} Instance;

static void logmsg(Instance *c, fmi2Status status, const char *fmt, ...) {
    char buf[256];
    va_list ap;
    if (!c->cb.logger) return;
    if (status == fmi2OK && !c->logging) return;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    c->cb.logger(c->cb.componentEnvironment, c->name, status, "logStatusError", "%s", buf);
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]) {
    (void)n; (void)cat;
    ((Instance *)c)->logging = on;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid,
                              fmi2String resources, const fmi2CallbackFunctions *cb,
                              fmi2Boolean visible, fmi2Boolean logging) {
    Instance *c;
    (void)resources; (void)visible;
    if (!cb || !cb->logger) return NULL;
    if (type != fmi2ModelExchange) {
        cb->logger(cb->componentEnvironment, name, fmi2Error, "logStatusError",
                   "this FMU implements Model Exchange only");
        return NULL;
    }
    if (!guid || strcmp(guid, MODEL_GUID) != 0) {
        cb->logger(cb->componentEnvironment, name, fmi2Error, "logStatusError",
                   "GUID %s does not match the binary's %s", guid ? guid : "(null)", MODEL_GUID);
        return NULL;
    }
    c = (Instance *)calloc(1, sizeof *c);
    if (!c) return NULL;
    qc_defaults(&c->d);
    c->mode = M_INSTANTIATED;
    c->logging = logging;
    c->cb = *cb;
    snprintf(c->name, sizeof c->name, "%s", name ? name : "quarter_car");
    return c;
}

void fmi2FreeInstance(fmi2Component c) { free(c); }

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDef, fmi2Real tol,
                               fmi2Real start, fmi2Boolean stopDef, fmi2Real stop) {
    (void)tolDef; (void)tol; (void)stopDef; (void)stop;
    ((Instance *)c)->time = start;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    ((Instance *)c)->mode = M_INIT;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    Instance *inst = (Instance *)c;
    const char *problem = qc_check(&inst->d);
    if (problem) {
        logmsg(inst, fmi2Error, "bad parameter: %s", problem);
        return fmi2Error;
    }
    inst->mode = M_EVENT;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    ((Instance *)c)->mode = M_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c) {
    Instance *inst = (Instance *)c;
    qc_defaults(&inst->d);
    inst->mode = M_INSTANTIATED;
    inst->time = 0.0;
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    Instance *inst = (Instance *)c;
    size_t i;
    for (i = 0; i < n; i++)
        if (qc_get_real(&inst->d, vr[i], &v[i]) != 0) {
            logmsg(inst, fmi2Error, "fmi2GetReal: unknown value reference %u", vr[i]);
            return fmi2Error;
        }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                       const fmi2Real v[]) {
    Instance *inst = (Instance *)c;
    size_t i;
    for (i = 0; i < n; i++) {
        const int fixed = vr[i] >= QC_VR_PARAM;
        if (fixed && inst->mode != M_INSTANTIATED && inst->mode != M_INIT) {
            logmsg(inst, fmi2Error, "fmi2SetReal: parameter %u is fixed after initialization",
                   vr[i]);
            return fmi2Error;
        }
        if (qc_set_real(&inst->d, vr[i], v[i]) != 0) {
            logmsg(inst, fmi2Error, "fmi2SetReal: value reference %u cannot be set", vr[i]);
            return fmi2Error;
        }
    }
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          fmi2Integer v[]) {
    Instance *inst = (Instance *)c;
    size_t i;
    for (i = 0; i < n; i++) {
        if (vr[i] != QC_VR_N_POINTS) {
            logmsg(inst, fmi2Error, "fmi2GetInteger: unknown value reference %u", vr[i]);
            return fmi2Error;
        }
        v[i] = inst->d.n_points;
    }
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          const fmi2Integer v[]) {
    Instance *inst = (Instance *)c;
    size_t i;
    for (i = 0; i < n; i++) {
        if (vr[i] != QC_VR_N_POINTS || (inst->mode != M_INSTANTIATED && inst->mode != M_INIT)) {
            logmsg(inst, fmi2Error, "fmi2SetInteger: value reference %u cannot be set", vr[i]);
            return fmi2Error;
        }
        inst->d.n_points = v[i];
        inst->d.dirty = 1;
    }
    return fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          fmi2Boolean v[]) {
    (void)c; (void)vr; (void)v;
    return n == 0 ? fmi2OK : fmi2Error;
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          const fmi2Boolean v[]) {
    (void)c; (void)vr; (void)v;
    return n == 0 ? fmi2OK : fmi2Error;
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                         fmi2String v[]) {
    (void)c; (void)vr; (void)v;
    return n == 0 ? fmi2OK : fmi2Error;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                         const fmi2String v[]) {
    (void)c; (void)vr; (void)v;
    return n == 0 ? fmi2OK : fmi2Error;
}

/* FMU state: a copy of the instance (canGetAndSetFMUstate="true") */
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state) {
    Instance *copy = *state ? (Instance *)*state : (Instance *)malloc(sizeof(Instance));
    if (!copy) return fmi2Error;
    memcpy(copy, c, sizeof(Instance));
    *state = copy;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state) {
    if (!state) return fmi2Error;
    memcpy(c, state, sizeof(Instance));
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *state) {
    (void)c;
    free(*state);
    *state = NULL;
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *size) {
    (void)c; (void)s; (void)size;
    return fmi2Error;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n) {
    (void)c; (void)s; (void)b; (void)n;
    return fmi2Error;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n,
                                   fmi2FMUstate *s) {
    (void)c; (void)b; (void)n; (void)s;
    return fmi2Error;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                        const fmi2ValueReference k[], size_t nk,
                                        const fmi2Real dk[], fmi2Real du[]) {
    (void)c; (void)u; (void)nu; (void)k; (void)nk; (void)dk; (void)du;
    return fmi2Error; /* providesDirectionalDerivative="false" */
}

/* Model Exchange */
fmi2Status fmi2EnterEventMode(fmi2Component c) {
    ((Instance *)c)->mode = M_EVENT;
    return fmi2OK;
}

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *info) {
    (void)c;
    memset(info, 0, sizeof *info);
    return fmi2OK;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) {
    ((Instance *)c)->mode = M_CONTINUOUS;
    return fmi2OK;
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSet, fmi2Boolean *enter,
                                       fmi2Boolean *terminate) {
    (void)c; (void)noSet;
    *enter = fmi2False;
    *terminate = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time) {
    ((Instance *)c)->time = time;
    return fmi2OK;
}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx) {
    Instance *inst = (Instance *)c;
    size_t k;
    if (nx != QC_NX) {
        logmsg(inst, fmi2Error, "fmi2SetContinuousStates: nx = %u, the model has %d",
               (unsigned)nx, QC_NX);
        return fmi2Error;
    }
    for (k = 0; k < QC_NX; k++) inst->d.x[ORDER[k]] = x[k];
    inst->d.dirty = 1;
    return fmi2OK;
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real der[], size_t nx) {
    Instance *inst = (Instance *)c;
    if (nx != QC_NX) return fmi2Error;
    size_t k;
    if (inst->d.dirty) qc_evaluate(&inst->d);
    for (k = 0; k < QC_NX; k++) der[k] = inst->d.der[ORDER[k]];
    return fmi2OK;
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real z[], size_t nz) {
    (void)c; (void)z;
    return nz == 0 ? fmi2OK : fmi2Error;
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    Instance *inst = (Instance *)c;
    size_t k;
    if (nx != QC_NX) return fmi2Error;
    for (k = 0; k < QC_NX; k++) x[k] = inst->d.x[ORDER[k]];
    return fmi2OK;
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    size_t i;
    (void)c;
    for (i = 0; i < nx; i++) x[i] = 1.0;
    return fmi2OK;
}
