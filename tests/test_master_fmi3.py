"""FMI semantics of the master on a probe FMU built here, FMI 2.0 and 3.0: an FMU that ends the simulation, a
Discard that is a failure, an early return the master declined, event mode and early return declined at
instantiation, hangs, crashes, non-finite outputs and SSD files on FMI 3.0 FMUs.

The probe (C, compiled with the machine's compiler into tmp_path) outputs its time ``y``; from the step that
crosses its parameter ``at`` on, it does what its parameter ``mode`` says (:data:`MODES`).
"""

import shutil
import subprocess
import zipfile

import numpy as np
import pytest
from fmpy import platform, platform_tuple, sharedLibraryExtension
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave

from fdi.fmi.master import CosimError, CoSimulation
from fdi.fmi.ssp import Component, Connection, Connector, SystemStructure, read_ssd, write_ssd

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc is needed to build the probe FMUs")

#: what the probe does in the step that crosses ``at``
MODES = {"normal": 0, "discard": 1, "terminate": 2, "early": 3, "terminate-discard": 4, "hang": 5, "crash": 6,
         "nan": 7, "error": 8, "terminate-no-time": 9, "terminate-after-error": 10}
AT, H = 0.55, 0.1  # the step from 0.5 to 0.6 (macro step 5) crosses it

COMMON = r"""
#include <math.h>
#include <stdbool.h>
#include <stdint.h>
#include <stdlib.h>
#define EXPORT __attribute__((visibility("default")))
typedef struct {
    double time, at, y, u; int32_t mode; bool event_mode_used, early_return_allowed; int ended;
    void *logger, *env;
} M;
static double *real(M *m, unsigned vr)
{
    m->y = m->mode == 7 && m->time >= m->at ? NAN : m->time;
    switch (vr) { case 0: return &m->time; case 2: return &m->at; case 3: return &m->y; case 4: return &m->u; }
    return NULL;
}
/* 1: do what the mode says in this step (it crosses 'at'); the time reached is then 'at' */
static int crossing(M *m, double t, double h) { return m->mode && m->mode != 7 && t + h > m->at + 1e-12; }
static void log_error(M *m);  /* mode 10: an ERROR message, then the request to end the simulation */
static void misbehave(M *m)
{
    volatile int spin = 1;
    if (m->mode == 5) while (spin) {}
    if (m->mode == 6) abort();
}
"""

FMI2 = COMMON + r"""
typedef void (*log2_t)(void *, const char *, int, const char *, const char *, ...);
EXPORT void *fmi2Instantiate(const char *n, int type, const char *guid, const char *res, void *const *cb, int vis,
                             int log)
{ M *m = calloc(1, sizeof(M)); m->at = 0.5; m->logger = cb[0]; m->env = cb[4]; return m; }
static void log_error(M *m) { ((log2_t)m->logger)(m->env, "P", 3, "logStatusError", "probe: step refused"); }
EXPORT void fmi2FreeInstance(void *c) { free(c); }
EXPORT int fmi2SetupExperiment(void *c, int td, double tol, double start, int sd, double stop)
{ ((M *)c)->time = start; return 0; }
EXPORT int fmi2EnterInitializationMode(void *c) { return 0; }
EXPORT int fmi2ExitInitializationMode(void *c) { return 0; }
EXPORT int fmi2Terminate(void *c) { return 0; }
EXPORT int fmi2GetReal(void *c, const unsigned *vr, size_t n, double *v)
{ for (size_t i = 0; i < n; i++) { double *p = real(c, vr[i]); if (!p) return 3; v[i] = *p; } return 0; }
EXPORT int fmi2SetReal(void *c, const unsigned *vr, size_t n, const double *v)
{ for (size_t i = 0; i < n; i++) { double *p = real(c, vr[i]); if (!p) return 3; *p = v[i]; } return 0; }
EXPORT int fmi2GetInteger(void *c, const unsigned *vr, size_t n, int *v)
{ for (size_t i = 0; i < n; i++) { if (vr[i] != 1) return 3; v[i] = ((M *)c)->mode; } return 0; }
EXPORT int fmi2SetInteger(void *c, const unsigned *vr, size_t n, const int *v)
{ for (size_t i = 0; i < n; i++) { if (vr[i] != 1) return 3; ((M *)c)->mode = v[i]; } return 0; }
EXPORT int fmi2DoStep(void *c, double t, double h, int no_prior)
{
    M *m = c;
    if (crossing(m, t, h)) {
        misbehave(m);
        if (m->mode == 1) return 2;
        if (m->mode == 10) log_error(m);
        if (m->mode == 2 || m->mode == 9 || m->mode == 10) { m->time = m->at; m->ended = 1; return 2; }
        if (m->mode == 8) return 3;
    }
    m->time = t + h;
    return 0;
}
EXPORT int fmi2GetBooleanStatus(void *c, int kind, int *v)
{ if (kind != 3) return 2; *v = ((M *)c)->ended; return 0; }
EXPORT int fmi2GetRealStatus(void *c, int kind, double *v)
{ if (kind != 2 || ((M *)c)->mode == 9) return 2; *v = ((M *)c)->time; return 0; }
"""

FMI3 = COMMON + r"""
EXPORT void *fmi3InstantiateCoSimulation(const char *n, const char *token, const char *res, bool vis, bool log,
                                         bool event_mode_used, bool early_return_allowed, const unsigned *req,
                                         size_t nreq, void *env, void *logger, void *update)
{
    M *m = calloc(1, sizeof(M));
    m->at = 0.5; m->event_mode_used = event_mode_used; m->early_return_allowed = early_return_allowed;
    m->logger = logger; m->env = env;
    return m;
}
typedef void (*log3_t)(void *, int, const char *, const char *);
static void log_error(M *m) { ((log3_t)m->logger)(m->env, 3, "logStatusError", "probe: step refused"); }
EXPORT void fmi3FreeInstance(void *c) { free(c); }
EXPORT int fmi3EnterInitializationMode(void *c, bool td, double tol, double start, bool sd, double stop)
{ ((M *)c)->time = start; return 0; }
EXPORT int fmi3ExitInitializationMode(void *c) { return 0; }
EXPORT int fmi3Terminate(void *c) { return 0; }
EXPORT int fmi3GetFloat64(void *c, const unsigned *vr, size_t n, double *v, size_t nv)
{ for (size_t i = 0; i < n; i++) { double *p = real(c, vr[i]); if (!p) return 3; v[i] = *p; } return 0; }
EXPORT int fmi3SetFloat64(void *c, const unsigned *vr, size_t n, const double *v, size_t nv)
{ for (size_t i = 0; i < n; i++) { double *p = real(c, vr[i]); if (!p) return 3; *p = v[i]; } return 0; }
EXPORT int fmi3GetInt32(void *c, const unsigned *vr, size_t n, int32_t *v, size_t nv)
{ for (size_t i = 0; i < n; i++) { if (vr[i] != 1) return 3; v[i] = ((M *)c)->mode; } return 0; }
EXPORT int fmi3SetInt32(void *c, const unsigned *vr, size_t n, const int32_t *v, size_t nv)
{ for (size_t i = 0; i < n; i++) { if (vr[i] != 1) return 3; ((M *)c)->mode = v[i]; } return 0; }
EXPORT int fmi3GetBoolean(void *c, const unsigned *vr, size_t n, bool *v, size_t nv)
{
    M *m = c;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] == 5) v[i] = m->event_mode_used; else if (vr[i] == 6) v[i] = m->early_return_allowed; else return 3;
    }
    return 0;
}
EXPORT int fmi3DoStep(void *c, double t, double h, bool no_prior, bool *event, bool *terminate, bool *early,
                      double *last)
{
    M *m = c;
    *event = false; *terminate = false; *early = false; *last = t + h;
    if (crossing(m, t, h)) {
        misbehave(m);
        if (m->mode == 1) return 2;
        if (m->mode == 8) return 3;
        m->time = m->at; *last = m->at;
        if (m->mode == 3) { *early = true; return 0; }
        if (m->mode == 10) log_error(m);
        *terminate = true;
        return m->mode == 4 ? 2 : 0;
    }
    m->time = t + h;
    return 0;
}
"""

MD2 = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="Probe" guid="{probe-2}" numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="Probe" canHandleVariableCommunicationStepSize="true"/>
  <ModelVariables>
    <ScalarVariable name="mode" valueReference="1" causality="parameter" variability="fixed"><Integer start="0"/>
    </ScalarVariable>
    <ScalarVariable name="at" valueReference="2" causality="parameter" variability="fixed"><Real start="0.5"/>
    </ScalarVariable>
    <ScalarVariable name="y" valueReference="3" causality="output"><Real/></ScalarVariable>
    <ScalarVariable name="u" valueReference="4" causality="input"><Real start="0"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure><Outputs><Unknown index="3"/></Outputs></ModelStructure>
</fmiModelDescription>
"""

MD3 = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="3.0" modelName="Probe" instantiationToken="{probe-3}">
  <CoSimulation modelIdentifier="Probe" canHandleVariableCommunicationStepSize="true" hasEventMode="true"
                mightReturnEarlyFromDoStep="true"/>
  <ModelVariables>
    <Float64 name="time" valueReference="0" causality="independent" variability="continuous"/>
    <Int32 name="mode" valueReference="1" causality="parameter" variability="fixed" start="0"/>
    <Float64 name="at" valueReference="2" causality="parameter" variability="fixed" start="0.5"/>
    <Float64 name="y" valueReference="3" causality="output"/>
    <Float64 name="u" valueReference="4" causality="input" start="0"/>
    <Boolean name="event_mode_used" valueReference="5" causality="output" variability="discrete"/>
    <Boolean name="early_return_allowed" valueReference="6" causality="output" variability="discrete"/>
  </ModelVariables>
  <ModelStructure><Output valueReference="3"/><Output valueReference="5"/><Output valueReference="6"/>
  </ModelStructure>
</fmiModelDescription>
"""


def _build(tmp, version):
    """The probe FMU of FMI ``version``: its functions, and every other function FMPy looks up, as stubs."""
    src, md, cls = (FMI2, MD2, FMU2Slave) if version == "2.0" else (FMI3, MD3, FMU3Slave)
    prefix = "fmi2" if version == "2.0" else "fmi3"
    defined = {line.split("(")[0].split()[-1].lstrip("*") for line in src.splitlines() if line.startswith("EXPORT")}
    stubs = "".join(f"EXPORT int {n}(void) {{ return 0; }}\n" for n in dir(cls)
                    if n.startswith(prefix) and n not in defined)
    folder = tmp / f"probe{version[0]}"
    folder.mkdir()
    (folder / "probe.c").write_text(src + stubs)
    plat = platform if version == "2.0" else platform_tuple
    lib = folder / f"Probe{sharedLibraryExtension}"
    subprocess.run(["gcc", "-shared", "-fPIC", "-O1", "-fvisibility=hidden", str(folder / "probe.c"), "-o", str(lib),
                    "-lm"], check=True, capture_output=True)
    path = tmp / f"Probe{version[0]}.fmu"
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("modelDescription.xml", md)
        zf.write(lib, f"binaries/{plat}/Probe{sharedLibraryExtension}")
    return path


@pytest.fixture(scope="module")
def probes(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("probes")
    return {v: _build(tmp, v) for v in ("2.0", "3.0")}


def alone(path):
    return SystemStructure("probe", "probe", {"P": Component("P", path.name)}, [])


def run(path, mode, loop="compiled", isolate=True, duration=1.0, timeout=None, record=("P.y",)):
    with CoSimulation(alone(path), replace={"P": path}, isolate=isolate, timeout=timeout) as cs:
        return cs.run(duration, H, parameters={"P.mode": MODES[mode], "P.at": AT}, record=list(record), loop=loop)


CONFIGS = [(v, loop, iso) for v in ("2.0", "3.0") for loop in ("compiled", "python") for iso in (True, False)]


@pytest.mark.parametrize("version,loop,isolate", CONFIGS)
def test_a_normal_run_reaches_its_stop_time(probes, version, loop, isolate):
    res = run(probes[version], "normal", loop, isolate)
    assert res.terminated_by is None and res.stop_time == pytest.approx(1.0, abs=1e-12) and len(res.data) == 11
    np.testing.assert_allclose(res.data["P.y"], res.data["time"], rtol=0, atol=1e-12)
    assert res.loop == loop


@pytest.mark.parametrize("version,loop,isolate", CONFIGS)
def test_an_fmu_that_ends_the_simulation_ends_the_run_with_what_was_recorded(probes, version, loop, isolate):
    """FMI 2: fmi2Discard with fmi2Terminated; FMI 3: terminateSimulation.  The run ends after the macro step it
    ended in (macro step 5, rows 0 .. 6): the result names the component and its last successful time, and the last
    row holds its outputs there (y = 0.55 at the grid time 0.6)."""
    res = run(probes[version], "terminate", loop, isolate)
    assert res.terminated_by == "P" and res.stop_time == pytest.approx(AT, abs=1e-12)
    assert len(res.data) == 7 and res.data["time"][-1] == pytest.approx(0.6, abs=1e-12)
    np.testing.assert_allclose(res.data["P.y"], [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, AT], rtol=0, atol=1e-12)


@pytest.mark.parametrize("loop", ["compiled", "python"])
def test_more_ways_to_end_the_simulation(probes, loop):
    """FMI 3 terminateSimulation with status fmi3Discard ends the run too; an FMI 2 FMU whose fmi2GetRealStatus
    gives no last successful time ended at the end of its step."""
    res = run(probes["3.0"], "terminate-discard", loop)
    assert res.terminated_by == "P" and res.stop_time == pytest.approx(AT, abs=1e-12) and len(res.data) == 7
    res = run(probes["2.0"], "terminate-no-time", loop)
    assert res.terminated_by == "P" and res.stop_time == pytest.approx(0.6, abs=1e-12) and len(res.data) == 7


@pytest.mark.parametrize("version,loop,isolate", CONFIGS)
def test_a_discard_without_termination_stays_an_error(probes, version, loop, isolate):
    with pytest.raises(CosimError, match=rf"component 'P' \(Probe{version[0]}.fmu\): fmi{version[0]}DoStep failed "
                                         r"with status DISCARD in macro step 5 at t = 0.5 s"):
        run(probes[version], "discard", loop, isolate)


@pytest.mark.parametrize("version,loop", [(v, loop) for v in ("2.0", "3.0") for loop in ("compiled", "python")])
def test_ending_the_simulation_after_logging_an_error_is_that_error(probes, version, loop):
    """pythonfmu answers fmi2Terminated true after every step its do_step refused, and the project's FMUs refuse a
    step that way, with an ERROR message: a request to end whose last message is an error is a failure."""
    what = "failed with status DISCARD" if version == "2.0" else \
        r"ended the simulation \(terminateSimulation\) after the FMU logged an error"
    with pytest.raises(CosimError, match=rf"component 'P' \(Probe{version[0]}.fmu\): fmi{version[0]}DoStep {what} "
                                         r"in macro step 5 at t = 0.5 s; FMU log:\n    \[ERROR\] probe: step refused"):
        run(probes[version], "terminate-after-error", loop)


@pytest.mark.parametrize("loop,isolate", [(loop, iso) for loop in ("compiled", "python") for iso in (True, False)])
def test_fmi3_is_instantiated_without_event_mode_and_early_return_and_an_early_return_is_an_error(probes, loop,
                                                                                                   isolate):
    """The probe declares hasEventMode and mightReturnEarlyFromDoStep; the master instantiates it with both off
    (what the FMU saw, as its outputs), and an FMU that still returns early is an error naming it."""
    res = run(probes["3.0"], "normal", loop, isolate, record=("P.event_mode_used", "P.early_return_allowed"))
    assert len(res.data) == 11
    assert not res.data["P.event_mode_used"].any() and not res.data["P.early_return_allowed"].any()
    with pytest.raises(CosimError, match=r"component 'P' \(Probe3.fmu\): fmi3DoStep returned early \(earlyReturn, "
                                         r"last successful time 0.55 s\) though it was instantiated with "
                                         r"earlyReturnAllowed = false in macro step 5 at t = 0.5 s"):
        run(probes["3.0"], "early", loop, isolate)


@pytest.mark.parametrize("loop", ["compiled", "python"])
def test_fmi3_failures_are_named_as_for_fmi2(probes, loop):
    """An ERROR status, a non-finite Float64 output, a hang (time-out) and a crash of an FMI 3 FMU: the component,
    the FMI 3 call, the macro step and the time."""
    p = probes["3.0"]
    with pytest.raises(CosimError, match=r"fmi3DoStep failed with status ERROR in macro step 5 at t = 0.5 s"):
        run(p, "error", loop)
    with pytest.raises(CosimError, match=r"component 'P' \(Probe3.fmu\): output y = nan at t = 0.6 s, after "
                                         r"fmi3DoStep in macro step 5 \(t = 0.5 s\)"):
        run(p, "nan", loop)
    with pytest.raises(CosimError, match=r"component 'P' \(Probe3.fmu\): fmi3DoStep did not return within 2 s in "
                                         r"macro step 5 \(t = 0.5 s\)"):
        run(p, "hang", loop, timeout=2)
    with pytest.raises(CosimError, match=r"component 'P' \(Probe3.fmu\): the FMU host process was killed by SIGABRT "
                                         r"during fmi3DoStep in macro step 5 \(t = 0.5 s\)"):
        run(p, "crash", loop)


def test_an_ssd_on_fmi3_fmus_with_ssp_real_connectors(probes, tmp_path):
    """An SSD file (SSP 1.0 Real connectors) wiring an FMI 2 probe's Real output into an FMI 3 probe's Float64 input
    and back: read, checked and run from the file; a connector of the wrong type is refused naming both types."""
    res_dir = tmp_path / "sys" / "resources"
    res_dir.mkdir(parents=True)
    for v, p in probes.items():
        shutil.copy(p, res_dir / p.name)
    comps = {"A": Component("A", "resources/Probe2.fmu", [Connector("y", "output", "Real"),
                                                          Connector("u", "input", "Real")]),
             "B": Component("B", "resources/Probe3.fmu", [Connector("y", "output", "Real"),
                                                          Connector("u", "input", "Real")])}
    s = SystemStructure("probes", "probes", comps, [Connection("A", "y", "B", "u"), Connection("B", "y", "A", "u")],
                        stop_time=1.0, step_size=H)
    write_ssd(tmp_path / "sys", s)
    with CoSimulation(tmp_path / "sys") as cs:
        res = cs.run(record=["A.y", "B.y"])
    assert len(res.data) == 11
    np.testing.assert_allclose(res.data["B.y"], res.data["time"], rtol=0, atol=1e-12)
    bad = read_ssd(tmp_path / "sys")
    bad.components["B"].connectors[0] = Connector("y", "output", "Integer")
    bad.connections = []
    with pytest.raises(CosimError, match=r"component 'B' \(Probe3.fmu\): SSD connector 'y' is a Integer but FMU "
                                         r"variable 'y' is a Float64; types must match"):
        CoSimulation(bad)
