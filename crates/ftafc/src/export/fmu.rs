//! FMI 2.0 co-simulation units: `modelDescription.xml` and the C glue that implements the
//! FMI functions on top of the generated controller (or closed loop).
//!
//! The controller unit: inputs are the measured states (and `y_d^(0..n)` with
//! `--reference input`); `fmi2DoStep(t_k, Ts)` takes one sample at `t_k` from the inputs set
//! before it and holds the result over `[t_k, t_k + Ts)`, so its outputs after the call are
//! the values the actuator applies during that step (`u` is 0 before the first step). The
//! communication step must be the board's sample period.
//!
//! The closed-loop unit has no inputs: `fmi2DoStep(t, h)` runs the board's samples and the
//! plant from `t` to `t + h` (any `h`), so that it can be simulated alone.

use super::c::implementation;
use super::{ExportError, Options, ReferenceMode, guid};
use crate::model::expr::c::literal;
use crate::scenario::Scenario;
use std::fmt::Write;

/// The FMI 2.0 headers of the Modelica Association (2-clause BSD), as shipped with FMPy.
pub const FMI2_HEADERS: [(&str, &str); 3] = [
    ("fmi2Functions.h", include_str!("fmi2/fmi2Functions.h")),
    (
        "fmi2FunctionTypes.h",
        include_str!("fmi2/fmi2FunctionTypes.h"),
    ),
    (
        "fmi2TypesPlatform.h",
        include_str!("fmi2/fmi2TypesPlatform.h"),
    ),
];

/// Which unit.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FmuKind {
    /// The controller alone (inputs: the measured states).
    Controller,
    /// Plant and controller (no inputs).
    ClosedLoop,
}

struct Var {
    name: String,
    description: String,
    vr: u32,
    input: bool,
    integer: bool,
    continuous: bool,
    start: f64,
    /// C expression of its value (outputs) or the lvalue it sets (inputs), over `c`.
    c: String,
}

fn variables(s: &Scenario, kind: FmuKind, o: &Options) -> Vec<Var> {
    let n = s.design.order();
    let mut v = Vec::new();
    let var = |name: String, description: String, vr, input, integer, continuous, start, c| Var {
        name,
        description,
        vr,
        input,
        integer,
        continuous,
        start,
        c,
    };
    let labels = &s.labels.state_names;
    let board = match kind {
        FmuKind::Controller => "c->board",
        FmuKind::ClosedLoop => "c->loop.board",
    };
    for i in 0..n {
        let desc = format!("state {} ({})", i + 1, labels.get(i).map_or("", |s| s));
        v.push(match kind {
            FmuKind::Controller => var(
                format!("x{}", i + 1),
                format!("measured {desc}"),
                1 + i as u32,
                true,
                false,
                true,
                s.x0[i],
                format!("c->x[{i}]"),
            ),
            FmuKind::ClosedLoop => var(
                format!("x{}", i + 1),
                format!("plant {desc}"),
                1 + i as u32,
                false,
                false,
                true,
                s.x0[i],
                format!("c->loop.x[{i}]"),
            ),
        });
    }
    if kind == FmuKind::Controller && o.reference == ReferenceMode::Input {
        let mut yd = [0.0; crate::scalar::MAX_ORDER + 1];
        crate::reference::Reference::derivatives(&s.reference, 0.0, &mut yd[..n + 1]);
        for j in 0..=n {
            v.push(var(
                format!("yd{j}"),
                format!("reference derivative y_d^({j})"),
                101 + j as u32,
                true,
                false,
                true,
                yd[j],
                format!("c->yd[{j}]"),
            ));
        }
    }
    let applied = match kind {
        FmuKind::Controller => format!("{board}.u"),
        FmuKind::ClosedLoop => "c->loop.u".to_string(),
    };
    v.push(var(
        "u".into(),
        "control input applied by the actuator".into(),
        1001,
        false,
        false,
        false,
        0.0,
        applied,
    ));
    v.push(var(
        "u_cmd".into(),
        "controller command before the actuator's limits".into(),
        1002,
        false,
        false,
        false,
        0.0,
        format!("{board}.out.u"),
    ));
    v.push(var(
        "z1".into(),
        "tracking error x1 - y_d at the last sample".into(),
        1003,
        false,
        false,
        false,
        0.0,
        format!("{board}.out.z[0]"),
    ));
    for i in 0..n {
        v.push(var(
            format!("thetahat{}", i + 1),
            format!("adaptive parameter thetahat_{}", i + 1),
            1011 + i as u32,
            false,
            false,
            false,
            s.state0.theta()[i],
            format!("{board}.theta[{i}]"),
        ));
    }
    v.push(var(
        "zeta".into(),
        "Nussbaum argument zeta".into(),
        1021,
        false,
        false,
        false,
        s.state0.zeta,
        format!("{board}.zeta"),
    ));
    v.push(var(
        "status".into(),
        "0 running; else the code of the fault that stopped the board (see export.md)".into(),
        2001,
        false,
        true,
        false,
        0.0,
        match kind {
            FmuKind::Controller => format!("{board}.status"),
            FmuKind::ClosedLoop => "c->loop.status".into(),
        },
    ));
    v
}

fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// The FMU's `modelDescription.xml`; `sources` is the unit's generated C (its GUID is a hash
/// of it).
pub fn model_description(
    s: &Scenario,
    kind: FmuKind,
    o: &Options,
    sources: &str,
) -> Result<String, ExportError> {
    let imp = implementation(s)?;
    let vars = variables(s, kind, o);
    let id = &o.prefix;
    let mut x = String::new();
    let _ = writeln!(x, "<?xml version=\"1.0\" encoding=\"UTF-8\"?>");
    let _ = writeln!(
        x,
        "<fmiModelDescription fmiVersion=\"2.0\" modelName=\"{}\" guid=\"{}\"\n  description=\"{}\"\n  \
         generationTool=\"ftafc {}\" variableNamingConvention=\"flat\" numberOfEventIndicators=\"0\">",
        xml_escape(&s.name),
        guid(sources),
        match kind {
            FmuKind::Controller =>
                "ftafc finite-time adaptive fuzzy tracking controller on its board",
            FmuKind::ClosedLoop => "ftafc plant and board in one closed loop",
        },
        env!("CARGO_PKG_VERSION")
    );
    let _ = writeln!(
        x,
        "  <CoSimulation modelIdentifier=\"{id}\" canHandleVariableCommunicationStepSize=\"{}\" \
         canInterpolateInputs=\"false\" canBeInstantiatedOnlyOncePerProcess=\"false\" \
         canNotUseMemoryManagementFunctions=\"false\" canGetAndSetFMUstate=\"false\" \
         canSerializeFMUstate=\"false\" providesDirectionalDerivative=\"false\"/>",
        kind == FmuKind::ClosedLoop
    );
    let _ = writeln!(
        x,
        "  <DefaultExperiment startTime=\"0\" stopTime=\"{}\" stepSize=\"{}\"/>",
        s.options.t_end,
        match kind {
            FmuKind::Controller => imp.sample_time,
            FmuKind::ClosedLoop => s.options.output_step,
        }
    );
    let _ = writeln!(x, "  <ModelVariables>");
    for (k, v) in vars.iter().enumerate() {
        let causality = if v.input { "input" } else { "output" };
        let variability = if v.integer || !v.continuous {
            "discrete"
        } else {
            "continuous"
        };
        let initial = if v.input { "" } else { " initial=\"exact\"" };
        let _ = writeln!(
            x,
            "    <!-- index {} -->\n    <ScalarVariable name=\"{}\" valueReference=\"{}\" description=\"{}\" \
             causality=\"{causality}\" variability=\"{variability}\"{initial}>",
            k + 1,
            v.name,
            v.vr,
            xml_escape(&v.description)
        );
        if v.integer {
            let _ = writeln!(x, "      <Integer start=\"{}\"/>", v.start as i64);
        } else {
            let _ = writeln!(x, "      <Real start=\"{:e}\"/>", v.start);
        }
        let _ = writeln!(x, "    </ScalarVariable>");
    }
    let _ = writeln!(x, "  </ModelVariables>\n  <ModelStructure>\n    <Outputs>");
    for (k, v) in vars.iter().enumerate() {
        if !v.input {
            let _ = writeln!(x, "      <Unknown index=\"{}\"/>", k + 1);
        }
    }
    let _ = writeln!(
        x,
        "    </Outputs>\n  </ModelStructure>\n</fmiModelDescription>"
    );
    Ok(x)
}

/// The FMI glue `fmu.c` of the unit.
pub fn fmu_glue(
    s: &Scenario,
    kind: FmuKind,
    o: &Options,
    sources: &str,
) -> Result<String, ExportError> {
    let imp = implementation(s)?;
    let vars = variables(s, kind, o);
    let p = &o.prefix;
    let up = p.to_ascii_uppercase();
    let n = s.design.order();
    let mut c = String::new();
    let (include, core) = match kind {
        FmuKind::Controller => (format!("{p}.h"), format!("{p}_state board;")),
        FmuKind::ClosedLoop => (format!("{p}_loop.h"), format!("{p}_loop loop;")),
    };
    let inputs = match kind {
        FmuKind::Controller => {
            let yd = if o.reference == ReferenceMode::Input {
                format!("\n    {p}_real yd[{up}_N + 1];")
            } else {
                String::new()
            };
            format!("\n    {p}_real x[{up}_N];{yd}")
        }
        FmuKind::ClosedLoop => String::new(),
    };
    let _ = writeln!(
        c,
        "/* fmu.c: the FMI 2.0 co-simulation functions of '{p}', generated by ftafc {}. */\n\n\
         #include <stdarg.h>\n#include <stdio.h>\n#include <string.h>\n#include <math.h>\n\
         #include \"fmi2Functions.h\"\n#include \"{include}\"\n\n#define FT_GUID \"{}\"\n\n\
         typedef struct {{\n    fmi2CallbackFunctions cb;\n    char name[128];\n    {core}{inputs}\n    \
         fmi2Real time;\n}} ft_instance;\n",
        env!("CARGO_PKG_VERSION"),
        guid(sources)
    );
    // Reset of the instance to its start values.
    let mut start = String::new();
    match kind {
        FmuKind::Controller => {
            let _ = writeln!(start, "    {p}_init(&c->board);");
        }
        FmuKind::ClosedLoop => {
            let _ = writeln!(start, "    {p}_loop_init(&c->loop);");
        }
    }
    for v in vars.iter().filter(|v| v.input) {
        let _ = writeln!(start, "    {} = {};", v.c, literal(v.start, false));
    }
    let _ = writeln!(
        c,
        "static void ft_start(ft_instance *c)\n{{\n{start}    c->time = 0;\n}}\n\n\
         static void ft_log(ft_instance *c, fmi2Status status, const char *category, const char *message)\n{{\n    \
         if (c->cb.logger) c->cb.logger(c->cb.componentEnvironment, c->name, status, category, \"%s\", message);\n}}\n"
    );
    let _ = writeln!(
        c,
        "const char *fmi2GetTypesPlatform(void) {{ return fmi2TypesPlatform; }}\n\
         const char *fmi2GetVersion(void) {{ return fmi2Version; }}\n\
         fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[])\n\
         {{ (void)c; (void)on; (void)n; (void)cat; return fmi2OK; }}\n\n\
         fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String location,\n    \
         const fmi2CallbackFunctions *cb, fmi2Boolean visible, fmi2Boolean logging)\n{{\n    ft_instance *c;\n    \
         (void)location; (void)visible; (void)logging;\n    \
         if (!cb || !cb->allocateMemory || !cb->freeMemory) return NULL;\n    \
         if (type != fmi2CoSimulation || !guid || strcmp(guid, FT_GUID) != 0) {{\n        \
         if (cb->logger) cb->logger(cb->componentEnvironment, name, fmi2Error, \"error\", \"%s\",\n            \
         type != fmi2CoSimulation ? \"only co-simulation is provided\" : \"the GUID is not this unit's\");\n        \
         return NULL;\n    }}\n    c = (ft_instance *)cb->allocateMemory(1, sizeof(ft_instance));\n    \
         if (!c) return NULL;\n    c->cb = *cb;\n    strncpy(c->name, name ? name : \"{p}\", sizeof c->name - 1);\n    \
         c->name[sizeof c->name - 1] = 0;\n    ft_start(c);\n    return c;\n}}\n\n\
         void fmi2FreeInstance(fmi2Component c)\n{{\n    ft_instance *i = (ft_instance *)c;\n    \
         if (i) i->cb.freeMemory(i);\n}}\n\n\
         fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDefined, fmi2Real tol, fmi2Real start,\n    \
         fmi2Boolean stopDefined, fmi2Real stop)\n{{\n    (void)tolDefined; (void)tol; (void)stopDefined; (void)stop;\n    \
         if (start != 0) {{\n        ft_log((ft_instance *)c, fmi2Error, \"error\", \"the run starts at t = 0\");\n        \
         return fmi2Error;\n    }}\n    return fmi2OK;\n}}\n\n\
         fmi2Status fmi2EnterInitializationMode(fmi2Component c) {{ (void)c; return fmi2OK; }}\n\
         fmi2Status fmi2ExitInitializationMode(fmi2Component c) {{ (void)c; return fmi2OK; }}\n\
         fmi2Status fmi2Terminate(fmi2Component c) {{ (void)c; return fmi2OK; }}\n\
         fmi2Status fmi2Reset(fmi2Component c) {{ ft_start((ft_instance *)c); return fmi2OK; }}\n"
    );
    // Getters and setters.
    let mut get_real = String::new();
    let mut get_int = String::new();
    let mut set_real = String::new();
    for v in &vars {
        if v.input {
            let _ = writeln!(
                set_real,
                "        case {}: {} = ({p}_real)value[k]; break;",
                v.vr, v.c
            );
        }
        if v.integer {
            let _ = writeln!(
                get_int,
                "        case {}: value[k] = (fmi2Integer)({}); break;",
                v.vr, v.c
            );
        } else {
            let _ = writeln!(
                get_real,
                "        case {}: value[k] = (fmi2Real)({}); break;",
                v.vr, v.c
            );
        }
    }
    let unknown = "        default:\n            ft_log(c, fmi2Error, \"error\", \"unknown value reference\");\n            return fmi2Error;";
    let _ = writeln!(
        c,
        "fmi2Status fmi2GetReal(fmi2Component i, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])\n{{\n    \
         ft_instance *c = (ft_instance *)i;\n    size_t k;\n    for (k = 0; k < nvr; ++k) {{\n        switch (vr[k]) {{\n\
         {get_real}{unknown}\n        }}\n    }}\n    return fmi2OK;\n}}\n\n\
         fmi2Status fmi2GetInteger(fmi2Component i, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[])\n{{\n    \
         ft_instance *c = (ft_instance *)i;\n    size_t k;\n    for (k = 0; k < nvr; ++k) {{\n        switch (vr[k]) {{\n\
         {get_int}{unknown}\n        }}\n    }}\n    return fmi2OK;\n}}\n"
    );
    if set_real.is_empty() {
        let _ = writeln!(
            c,
            "fmi2Status fmi2SetReal(fmi2Component i, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])\n{{\n    \
             (void)vr; (void)value;\n    if (nvr == 0) return fmi2OK;\n    \
             ft_log((ft_instance *)i, fmi2Error, \"error\", \"this unit has no real inputs\");\n    return fmi2Error;\n}}\n"
        );
    } else {
        let _ = writeln!(
            c,
            "fmi2Status fmi2SetReal(fmi2Component i, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])\n{{\n    \
             ft_instance *c = (ft_instance *)i;\n    size_t k;\n    for (k = 0; k < nvr; ++k) {{\n        switch (vr[k]) {{\n\
             {set_real}{unknown}\n        }}\n    }}\n    return fmi2OK;\n}}\n"
        );
    }
    let _ = writeln!(
        c,
        "static fmi2Status ft_unsupported(fmi2Component c, const char *what)\n{{\n    \
         ft_log((ft_instance *)c, fmi2Error, \"error\", what);\n    return fmi2Error;\n}}\n\n\
         fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[])\n\
         {{ (void)vr; (void)value; return nvr ? ft_unsupported(c, \"no Boolean variables\") : fmi2OK; }}\n\
         fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[])\n\
         {{ (void)vr; (void)value; return nvr ? ft_unsupported(c, \"no String variables\") : fmi2OK; }}\n\
         fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[])\n\
         {{ (void)vr; (void)value; return nvr ? ft_unsupported(c, \"no Integer inputs\") : fmi2OK; }}\n\
         fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[])\n\
         {{ (void)vr; (void)value; return nvr ? ft_unsupported(c, \"no Boolean variables\") : fmi2OK; }}\n\
         fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[])\n\
         {{ (void)vr; (void)value; return nvr ? ft_unsupported(c, \"no String variables\") : fmi2OK; }}\n\
         fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) {{ (void)s; return ft_unsupported(c, \"no FMU state\"); }}\n\
         fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) {{ (void)s; return ft_unsupported(c, \"no FMU state\"); }}\n\
         fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) {{ (void)s; return ft_unsupported(c, \"no FMU state\"); }}\n\
         fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *size)\n\
         {{ (void)s; (void)size; return ft_unsupported(c, \"no FMU state\"); }}\n\
         fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t size)\n\
         {{ (void)s; (void)b; (void)size; return ft_unsupported(c, \"no FMU state\"); }}\n\
         fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t size, fmi2FMUstate *s)\n\
         {{ (void)s; (void)b; (void)size; return ft_unsupported(c, \"no FMU state\"); }}\n\
         fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,\n    \
         const fmi2ValueReference k[], size_t nk, const fmi2Real dk[], fmi2Real du[])\n\
         {{ (void)u; (void)nu; (void)k; (void)nk; (void)dk; (void)du; return ft_unsupported(c, \"no directional derivatives\"); }}\n\
         fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,\n    \
         const fmi2Integer order[], const fmi2Real value[])\n\
         {{ (void)vr; (void)nvr; (void)order; (void)value; return ft_unsupported(c, \"inputs are not interpolated\"); }}\n\
         fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,\n    \
         const fmi2Integer order[], fmi2Real value[])\n\
         {{ (void)vr; (void)nvr; (void)order; (void)value; return ft_unsupported(c, \"no output derivatives\"); }}\n\
         fmi2Status fmi2CancelStep(fmi2Component c) {{ return ft_unsupported(c, \"steps are not asynchronous\"); }}\n\
         fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *v) {{ (void)s; (void)v; return ft_unsupported(c, \"no status\"); }}\n\
         fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *v)\n\
         {{\n    if (s == fmi2LastSuccessfulTime) {{\n        *v = ((ft_instance *)c)->time;\n        return fmi2OK;\n    }}\n    \
         return ft_unsupported(c, \"no such status\");\n}}\n\
         fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *v) {{ (void)s; (void)v; return ft_unsupported(c, \"no status\"); }}\n\
         fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v) {{ (void)s; (void)v; return ft_unsupported(c, \"no status\"); }}\n\
         fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *v) {{ (void)s; (void)v; return ft_unsupported(c, \"no status\"); }}\n"
    );
    // The step.
    let fault_message = "    {\n        char msg[256];\n        snprintf(msg, sizeof msg, \"the board stopped at t = %.17g: status %d \
         (1 funnel exit, 2 state constraint, 3 virtual control, 4 Nussbaum overflow, 5 non-finite, \
         6 step size underflow), fault index %d\", (double)at, st, (int)index);\n        \
         ft_log(c, fmi2Discard, \"fault\", msg);\n    }\n    return fmi2Discard;";
    match kind {
        FmuKind::Controller => {
            let step = if o.reference == ReferenceMode::Input {
                format!("{p}_step(&c->board, ({p}_real)t, c->x, c->yd, &u)")
            } else {
                format!("{p}_step(&c->board, ({p}_real)t, c->x, &u)")
            };
            let _ = writeln!(
                c,
                "fmi2Status fmi2DoStep(fmi2Component i, fmi2Real t, fmi2Real h, fmi2Boolean noPrior)\n{{\n    \
                 ft_instance *c = (ft_instance *)i;\n    {p}_real u;\n    int st;\n    double at = t;\n    int32_t index;\n    \
                 (void)noPrior;\n    if (c->board.status != {up}_OK) return fmi2Discard;\n    \
                 if (fabs(h - {ts}) > 1e-9 * {ts}) {{\n        \
                 ft_log(c, fmi2Error, \"error\", \"the communication step must be the board's sample period {ts} s\");\n        \
                 return fmi2Error;\n    }}\n    st = {step};\n    index = c->board.out.fault_index;\n    \
                 if (st == {up}_OK) {{\n        c->time = t + h;\n        return fmi2OK;\n    }}\n{fault_message}\n}}",
                ts = literal(imp.sample_time, false),
            );
        }
        FmuKind::ClosedLoop => {
            let _ = writeln!(
                c,
                "fmi2Status fmi2DoStep(fmi2Component i, fmi2Real t, fmi2Real h, fmi2Boolean noPrior)\n{{\n    \
                 ft_instance *c = (ft_instance *)i;\n    int st;\n    double at;\n    int32_t index;\n    (void)noPrior;\n    \
                 if (c->loop.status != {up}_OK) return fmi2Discard;\n    \
                 if (fabs(t - c->loop.t) > 1e-9 * fmax(1.0, fabs(t))) {{\n        \
                 ft_log(c, fmi2Error, \"error\", \"doStep must continue from the last communication point\");\n        \
                 return fmi2Error;\n    }}\n    st = {p}_loop_advance(&c->loop, t + h);\n    at = c->loop.fault_time;\n    \
                 index = c->loop.fault_index;\n    if (st == {up}_OK) {{\n        c->time = t + h;\n        return fmi2OK;\n    }}\n\
                 {fault_message}\n}}"
            );
        }
    }
    let _ = n;
    Ok(c)
}
