"""Co-simulation FMUs built in the tests: C models compiled with gcc against the FMI headers fmpy ships.

A model is a list of Float64 variables (value reference = index) with a ``do_step`` in C; `build_fmu` wraps it in
the FMI 2.0 or 3.0 co-simulation API, writes its modelDescription.xml and zips both into a ``.fmu``. fmpy binds
every function of the FMI API when it loads a binary, so the functions a model does not use are exported as stubs
that return fmiError.
"""

from __future__ import annotations

import inspect
import re
import shutil
import subprocess
import zipfile
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import escape

import pytest


@dataclass(frozen=True)
class Var:
    name: str
    causality: str  # parameter, input, output, local
    start: float = 0.0
    unit: str = ""
    description: str = ""
    type: str = "Real"  # Real, Integer or Boolean (all held as doubles in the C model)


# toy.area's equations (federates/apps/toy.py) in C, in the same order of floating-point operations, so the FMU's
# outputs equal the Python federate's bit for bit
AREA_VARS = [
    Var("h_s", "parameter", 5.0, "s", "inertia constant H"),
    Var("d_pu", "parameter", 1.0, "1", "load damping D"),
    Var("r_pu", "parameter", 0.05, "1", "governor droop R"),
    Var("t_tie_pu", "parameter", 2.0, "1/rad", "synchronising coefficient"),
    Var("t_gov_s", "parameter", 0.5, "s", "governor-turbine time constant"),
    Var("ki_agc", "parameter", 0.0, "1/s", "integral AGC gain"),
    Var("bias_pu", "parameter", 20.0, "1", "frequency bias B"),
    Var("load_step_pu", "parameter", 0.0, "1", "load step"),
    Var("load_step_at", "parameter", 1.0, "s", "time of the load step"),
    Var("f0_hz", "parameter", 60.0, "Hz", "nominal frequency"),
    Var("delta_other", "input", 0.0, "rad", "the neighbour's angle"),
    Var("f_hz", "output", 60.0, "Hz", "area frequency"),
    Var("delta", "output", 0.0, "rad", "area angle"),
    Var("p_tie", "output", 0.0, "1", "tie export"),
    Var("df", "local", 0.0, "1", "frequency deviation"),
    Var("pm", "local", 0.0, "1", "mechanical power"),
    Var("agc", "local", 0.0, "1", "AGC output"),
]

AREA_STEP = """
    (void)cp;
    double dt = h;
    double load = (cp + h >= LOAD_STEP_AT - 0.5 * h) ? LOAD_STEP_PU : 0.0;  /* toy.area: t >= load_step_at */
    P_TIE = T_TIE_PU * (DELTA - DELTA_OTHER);
    double ace = P_TIE + BIAS_PU * DF;
    AGC -= KI_AGC * ace * dt;
    PM += dt / T_GOV_S * (AGC - DF / R_PU - PM);
    DF += dt / (2 * H_S) * (PM - load - D_PU * DF - P_TIE);
    DELTA += dt * 2 * M_PI * F0_HZ * DF;
    F_HZ = F0_HZ * (1 + DF);
"""
AREA_INIT = "    P_TIE = T_TIE_PU * (DELTA - DELTA_OTHER);\n    F_HZ = F0_HZ * (1 + DF);\n"

# y(t+h) = y + h * (gain * u - y): a first-order lag, for FMI 3.0 and the crossing tests
LAG_VARS = [
    Var("gain", "parameter", 1.0, "1", "gain"),
    Var("u", "input", 0.0, "kW", "input"),
    Var("y", "output", 0.0, "kW", "output"),
]
LAG_STEP = "    (void)cp;\n    Y += h * (GAIN * U - Y);\n"
# Integer and Boolean variables: y = on ? 2 mode : -1, big = mode > 3
MODE_VARS = [
    Var("on", "parameter", 0, type="Boolean"),
    Var("mode", "input", 0, type="Integer"),
    Var("y", "output", 0, "1"),
    Var("big", "output", 0, type="Boolean"),
]
MODE_INIT = "    Y = ON ? 2 * MODE : -1;\n    BIG = MODE > 3;\n"
MODE_STEP = "    (void)cp; (void)h;\n" + MODE_INIT

# the lag that fails (fmiError) in the step starting at 0.5 s
FAILING_STEP = "    if (cp >= 0.5) return 3;\n    Y += h * (GAIN * U - Y);\n"

_COMMON = r"""
#include <math.h>
#include <stdlib.h>
#include <string.h>
#define NV %(nv)d
typedef struct { double r[NV]; } Model;
%(defines)s
static const double START[NV] = {%(starts)s};
static const int TYPE[NV] = {%(types)s};  /* 0 Real, 1 Integer, 2 Boolean */
#define BAD(vr, type) ((vr) >= NV || TYPE[vr] != (type))  /* a getter or setter of another type fails */
static void model_init(double *r) { %(init)s }
static int model_step(double *r, double cp, double h) {  /* 0: ok, else an fmiStatus */
%(step)s
    return 0;
}
"""

_FMI2 = r"""
#include "fmi2Functions.h"
const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }
fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]) {
    (void)c; (void)on; (void)n; (void)cat; return fmi2OK; }
fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String res,
                              const fmi2CallbackFunctions *cb, fmi2Boolean vis, fmi2Boolean log) {
    (void)name; (void)guid; (void)res; (void)cb; (void)vis; (void)log;
    if (type != fmi2CoSimulation) return NULL;
    Model *m = calloc(1, sizeof(Model)); memcpy(m->r, START, sizeof START); return m; }
void fmi2FreeInstance(fmi2Component c) { free(c); }
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean td, fmi2Real tol, fmi2Real t0, fmi2Boolean sd,
                               fmi2Real t1) { (void)c; (void)td; (void)tol; (void)t0; (void)sd; (void)t1;
    return fmi2OK; }
fmi2Status fmi2EnterInitializationMode(fmi2Component c) { (void)c; return fmi2OK; }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { model_init(((Model *)c)->r); return fmi2OK; }
fmi2Status fmi2Terminate(fmi2Component c) { (void)c; return fmi2OK; }
fmi2Status fmi2Reset(fmi2Component c) { memcpy(((Model *)c)->r, START, sizeof START); return fmi2OK; }
fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    for (size_t i = 0; i < n; i++) { if (BAD(vr[i], 0)) return fmi2Error; v[i] = ((Model *)c)->r[vr[i]]; }
    return fmi2OK; }
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    for (size_t i = 0; i < n; i++) { if (BAD(vr[i], 0)) return fmi2Error; ((Model *)c)->r[vr[i]] = v[i]; }
    return fmi2OK; }
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) {
    for (size_t i = 0; i < n; i++) { if (BAD(vr[i], 1)) return fmi2Error; v[i] = (fmi2Integer)((Model *)c)->r[vr[i]]; }
    return fmi2OK; }
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]) {
    for (size_t i = 0; i < n; i++) { if (BAD(vr[i], 1)) return fmi2Error; ((Model *)c)->r[vr[i]] = v[i]; }
    return fmi2OK; }
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) {
    for (size_t i = 0; i < n; i++) { if (BAD(vr[i], 2)) return fmi2Error; v[i] = ((Model *)c)->r[vr[i]] != 0; }
    return fmi2OK; }
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]) {
    for (size_t i = 0; i < n; i++) { if (BAD(vr[i], 2)) return fmi2Error; ((Model *)c)->r[vr[i]] = v[i] ? 1 : 0; }
    return fmi2OK; }
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real cp, fmi2Real h, fmi2Boolean no) {
    (void)no; return (fmi2Status)model_step(((Model *)c)->r, cp, h); }
"""

_FMI3 = r"""
#include "fmi3Functions.h"
const char *fmi3GetVersion(void) { return fmi3Version; }
fmi3Status fmi3SetDebugLogging(fmi3Instance c, fmi3Boolean on, size_t n, const fmi3String cat[]) {
    (void)c; (void)on; (void)n; (void)cat; return fmi3OK; }
fmi3Instance fmi3InstantiateCoSimulation(fmi3String name, fmi3String token, fmi3String res, fmi3Boolean vis,
        fmi3Boolean log, fmi3Boolean ev, fmi3Boolean early, const fmi3ValueReference req[], size_t nreq,
        fmi3InstanceEnvironment env, fmi3LogMessageCallback lm, fmi3IntermediateUpdateCallback iu) {
    (void)name; (void)token; (void)res; (void)vis; (void)log; (void)ev; (void)early; (void)req; (void)nreq;
    (void)env; (void)lm; (void)iu;
    Model *m = calloc(1, sizeof(Model)); memcpy(m->r, START, sizeof START); return m; }
void fmi3FreeInstance(fmi3Instance c) { free(c); }
fmi3Status fmi3EnterInitializationMode(fmi3Instance c, fmi3Boolean td, fmi3Float64 tol, fmi3Float64 t0,
                                       fmi3Boolean sd, fmi3Float64 t1) {
    (void)c; (void)td; (void)tol; (void)t0; (void)sd; (void)t1; return fmi3OK; }
fmi3Status fmi3ExitInitializationMode(fmi3Instance c) { model_init(((Model *)c)->r); return fmi3OK; }
fmi3Status fmi3EnterStepMode(fmi3Instance c) { (void)c; return fmi3OK; }
fmi3Status fmi3Terminate(fmi3Instance c) { (void)c; return fmi3OK; }
fmi3Status fmi3Reset(fmi3Instance c) { memcpy(((Model *)c)->r, START, sizeof START); return fmi3OK; }
fmi3Status fmi3GetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Float64 v[], size_t nv) {
    (void)nv;
    for (size_t i = 0; i < n; i++) { if (BAD(vr[i], 0)) return fmi3Error; v[i] = ((Model *)c)->r[vr[i]]; }
    return fmi3OK; }
fmi3Status fmi3SetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Float64 v[],
                          size_t nv) {
    (void)nv;
    for (size_t i = 0; i < n; i++) { if (BAD(vr[i], 0)) return fmi3Error; ((Model *)c)->r[vr[i]] = v[i]; }
    return fmi3OK; }
fmi3Status fmi3GetInt32(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Int32 v[], size_t nv) {
    (void)nv;
    for (size_t i = 0; i < n; i++) { if (BAD(vr[i], 1)) return fmi3Error; v[i] = (fmi3Int32)((Model *)c)->r[vr[i]]; }
    return fmi3OK; }
fmi3Status fmi3SetInt32(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Int32 v[], size_t nv) {
    (void)nv;
    for (size_t i = 0; i < n; i++) { if (BAD(vr[i], 1)) return fmi3Error; ((Model *)c)->r[vr[i]] = v[i]; }
    return fmi3OK; }
fmi3Status fmi3GetBoolean(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Boolean v[], size_t nv) {
    (void)nv;
    for (size_t i = 0; i < n; i++) { if (BAD(vr[i], 2)) return fmi3Error; v[i] = ((Model *)c)->r[vr[i]] != 0; }
    return fmi3OK; }
fmi3Status fmi3SetBoolean(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Boolean v[],
                          size_t nv) {
    (void)nv;
    for (size_t i = 0; i < n; i++) { if (BAD(vr[i], 2)) return fmi3Error; ((Model *)c)->r[vr[i]] = v[i] ? 1 : 0; }
    return fmi3OK; }
fmi3Status fmi3DoStep(fmi3Instance c, fmi3Float64 cp, fmi3Float64 h, fmi3Boolean no, fmi3Boolean *ev,
                      fmi3Boolean *term, fmi3Boolean *early, fmi3Float64 *last) {
    (void)no;
    *ev = fmi3False; *term = fmi3False; *early = fmi3False; *last = cp + h;
    return (fmi3Status)model_step(((Model *)c)->r, cp, h); }
"""


def _fmpy_functions(version: int) -> set[str]:
    """Every FMI function fmpy binds for a co-simulation FMU of this version."""
    if version == 2:
        from fmpy.fmi2 import FMU2Slave as Cls
    else:
        from fmpy.fmi3 import FMU3Slave as Cls  # type: ignore[assignment]
    prefix = f"fmi{version}"
    return {n for n, _ in inspect.getmembers(Cls) if n.startswith(prefix)}


def _xml(name: str, variables: list[Var], version: int, cosim: bool) -> str:
    units = sorted({v.unit for v in variables if v.unit})
    unit_defs = "<UnitDefinitions>" + "".join(f'<Unit name="{escape(u)}"/>' for u in units) + "</UnitDefinitions>"
    rows = []
    for i, v in enumerate(variables):
        variability = "fixed" if v.causality == "parameter" else "continuous" if v.type == "Real" else "discrete"
        initial = {"parameter": "exact", "input": "", "output": "calculated", "local": "calculated"}[v.causality]
        text = {"Real": repr(float(v.start)), "Integer": str(int(v.start)),
                "Boolean": "true" if v.start else "false"}[v.type]
        start = f' start="{text}"' if v.causality in {"parameter", "input"} else ""
        unit = f' unit="{escape(v.unit)}"' if v.unit and v.type == "Real" else ""
        ini = f' initial="{initial}"' if initial else ""
        head = (f'name="{escape(v.name)}" valueReference="{i}" causality="{v.causality}" variability="{variability}"'
                f'{ini} description="{escape(v.description)}"')
        if version == 2:
            rows.append(f"<ScalarVariable {head}><{v.type}{unit}{start}/></ScalarVariable>")
        else:
            tag = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean"}[v.type]
            rows.append(f"<{tag} {head}{unit}{start}/>")
    if version == 3:  # (FMI 3.0 requires the independent variable; it is not a model variable here)
        rows.append(f'<Float64 name="time" valueReference="{len(variables)}" causality="independent" '
                    'variability="continuous"/>')
    outputs = [i for i, v in enumerate(variables) if v.causality == "output"]
    if version == 2:
        iface = (f'<CoSimulation modelIdentifier="{name}" canHandleVariableCommunicationStepSize="true"/>' if cosim
                 else f'<ModelExchange modelIdentifier="{name}"/>')
        structure = ("<ModelStructure><Outputs>" + "".join(f'<Unknown index="{i + 1}"/>' for i in outputs)
                     + "</Outputs></ModelStructure>")
        return (f'<?xml version="1.0" encoding="UTF-8"?>\n<fmiModelDescription fmiVersion="2.0" modelName="{name}" '
                f'guid="{{{name}-guid}}" numberOfEventIndicators="0">{iface}{unit_defs}'
                f"<ModelVariables>{''.join(rows)}</ModelVariables>{structure}</fmiModelDescription>\n")
    iface = (f'<CoSimulation modelIdentifier="{name}" canHandleVariableCommunicationStepSize="true"/>' if cosim
             else f'<ModelExchange modelIdentifier="{name}"/>')
    structure = "<ModelStructure>" + "".join(f'<Output valueReference="{i}"/>' for i in outputs) + "</ModelStructure>"
    return (f'<?xml version="1.0" encoding="UTF-8"?>\n<fmiModelDescription fmiVersion="3.0" modelName="{name}" '
            f'instantiationToken="{{{name}-token}}">{iface}{unit_defs}'
            f"<ModelVariables>{''.join(rows)}</ModelVariables>{structure}</fmiModelDescription>\n")


def build_fmu(folder: Path, name: str, variables: list[Var], step_c: str, *, init_c: str = "", version: int = 2,
              cosim: bool = True) -> Path:
    """Compile the model into ``folder/<name>.fmu`` (FMI ``version`` 2 or 3) and return its path."""
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("building test FMUs needs gcc")
    import fmpy

    headers = Path(fmpy.__file__).parent / "c-code"
    build = folder / f"{name}.build"
    build.mkdir(parents=True, exist_ok=True)
    defines = "\n".join(f"#define {v.name.upper()} (r[{i}])" for i, v in enumerate(variables))
    starts = ", ".join(repr(float(v.start)) for v in variables)
    api = _FMI2 if version == 2 else _FMI3
    types = ", ".join(str({"Real": 0, "Integer": 1, "Boolean": 2}[v.type]) for v in variables)
    model = _COMMON % {"nv": len(variables), "defines": defines, "starts": starts, "types": types, "init": init_c,
                       "step": step_c}
    (build / "model.c").write_text(model + api)
    defined = {n for n in _fmpy_functions(version) if re.search(rf"[ *]{n}\(", api)}
    stubs = "".join(f"int {n}() {{ return 3; }}\n" for n in sorted(_fmpy_functions(version) - defined))
    (build / "stubs.c").write_text(stubs)  # (no FMI header here: the stubs take any arguments and fail)
    platform = "linux64" if version == 2 else "x86_64-linux"
    lib = build / f"{name}.so"
    # -ffp-contract=off: no fused multiply-add, so the C arithmetic rounds like Python's
    subprocess.run([gcc, "-shared", "-fPIC", "-O2", "-ffp-contract=off", "-std=gnu99", f"-I{headers}",
                    str(build / "model.c"), str(build / "stubs.c"), "-o", str(lib), "-lm"], check=True,
                   capture_output=True, timeout=120)
    fmu = folder / f"{name}.fmu"
    with zipfile.ZipFile(fmu, "w") as z:
        z.writestr("modelDescription.xml", _xml(name, variables, version, cosim))
        z.write(lib, f"binaries/{platform}/{name}.so")
    return fmu


if __name__ == "__main__":  # python -m tests.fmu_helpers FOLDER: build FOLDER/area.fmu (README, examples/fmu)
    import sys

    target = Path(sys.argv[1] if len(sys.argv) > 1 else "examples/fmu")
    path = build_fmu(target, "area", AREA_VARS, AREA_STEP, init_c=AREA_INIT, version=2)
    shutil.rmtree(target / "area.build")
    print(path)
