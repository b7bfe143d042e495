//! Device-free checks of every WGSL file: it is registered, it parses and validates with naga under its default
//! constants and under every combination of its `#if` flags, its `Params` matches the Rust struct (size, names,
//! offsets, types), and every host constant it declares is used and reaches naga exactly (so the Rust and WGSL
//! sides cannot silently drift).

use tg_gpu::gpu::ShaderSpec;

/// Every layer's shader list: the ops layer's and the renderer's.
fn all_shaders() -> Vec<&'static ShaderSpec> {
    tg_gpu::ops::SHADERS
        .iter()
        .chain(tg_gpu::render::gpu::SHADERS)
        .copied()
        .collect()
}

#[test]
fn every_shader_validates_with_naga() {
    for spec in all_shaders() {
        let consts = spec.resolve(&[]).unwrap();
        spec.validate(&consts).unwrap_or_else(|e| panic!("{e}"));
        let slots =
            tg_gpu::gpu::registry::reflect_slots(spec.name, &spec.validate(&consts).unwrap());
        assert!(slots.is_ok(), "{}: {:?}", spec.name, slots.err());
    }
}

/// The `#if NAME` flags a shader's source uses (its includes pasted in), sorted, each once.
fn if_flags(spec: &ShaderSpec) -> Vec<&'static str> {
    let mut flags: Vec<&'static str> = Vec::new();
    let src = tg_gpu::gpu::registry::INCLUDES
        .iter()
        .filter(|(n, _)| spec.source.contains(&format!("#include \"{n}\"")))
        .map(|(_, s)| *s)
        .chain([spec.source]);
    for text in src {
        for line in text.lines() {
            if let Some(name) = line.trim().strip_prefix("#if ") {
                let name = name.trim();
                if !flags.contains(&name) {
                    flags.push(name);
                }
            }
        }
    }
    flags.sort_unstable();
    flags
}

/// Every combination of a shader's `#if` flags (0 / 1 each), the other constants at their defaults.
fn variants(spec: &ShaderSpec) -> Vec<Vec<(&'static str, u32)>> {
    let flags = if_flags(spec);
    (0..1u32 << flags.len())
        .map(|bits| {
            let set: Vec<(&str, u32)> = flags
                .iter()
                .enumerate()
                .map(|(i, f)| (*f, (bits >> i) & 1))
                .collect();
            spec.resolve(&set)
                .unwrap_or_else(|e| panic!("#if flags must be host constants: {e}"))
        })
        .collect()
}

#[test]
fn every_if_variant_validates() {
    // Every combination of every `#if` flag a shader uses, not only the defaults: an optional feature's path
    // (subgroups, vec4 loads) is validated even where the test machine's device cannot run it.
    let mut n = 0;
    for spec in all_shaders() {
        for consts in variants(spec) {
            let module = spec
                .validate(&consts)
                .unwrap_or_else(|e| panic!("{consts:?}: {e}"));
            let u = tg_gpu::gpu::registry::reflect_uniform(&module)
                .unwrap_or_else(|| panic!("{}: no uniform Params at binding 0", spec.name));
            let wrong = spec.params.mismatches(&u);
            assert!(wrong.is_empty(), "{} {consts:?}: {wrong:?}", spec.name);
            n += 1;
        }
    }
    // fps (SUBGROUPS) and batchnorm (VEC4) have a flag each.
    assert!(n >= all_shaders().len() + 2, "{n} variants");
}

#[test]
fn optional_feature_paths_validate_too() {
    // The subgroup path with a cache size other than the default.
    use tg_gpu::ops::fps::FPS;
    let consts = FPS.resolve(&[("SUBGROUPS", 1), ("R", 3)]).unwrap();
    FPS.validate(&consts).unwrap_or_else(|e| panic!("{e}"));
}

#[test]
fn if_flags_are_found() {
    assert_eq!(if_flags(tg_gpu::ops::fps::FPS.spec()), ["SUBGROUPS"]);
    assert_eq!(variants(tg_gpu::ops::batchnorm::BATCHNORM.spec()).len(), 2);
}

#[test]
fn every_shader_file_is_registered_once() {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/shaders");
    let mut files: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().to_string())
        .filter(|n| n.ends_with(".wgsl"))
        .collect();
    files.sort();
    for f in &files {
        let src = std::fs::read_to_string(format!("{dir}/{f}")).unwrap();
        let n = all_shaders().iter().filter(|s| s.source == src).count();
        assert_eq!(
            n, 1,
            "shaders/{f} is registered {n} times in a layer's SHADERS list"
        );
    }
    assert_eq!(
        files.len(),
        all_shaders().len(),
        "a SHADERS list names a shader that is not a file in shaders/"
    );
}

#[test]
fn host_constants_are_used_and_not_redeclared() {
    for spec in all_shaders() {
        let names = spec
            .consts
            .iter()
            .map(|(n, _)| *n)
            .chain(spec.floats.iter().map(|(n, _)| *n));
        for name in names {
            let uses = identifier_uses(spec.source, name);
            assert!(
                uses > 0,
                "{}: host constant {name} is never used",
                spec.name
            );
            assert!(
                !spec.source.contains(&format!("const {name}:"))
                    && !spec.source.contains(&format!("const {name} "))
                    && !spec.source.contains(&format!("override {name}")),
                "{}: {name} is declared in WGSL too; it must come from Rust only",
                spec.name
            );
        }
    }
}

#[test]
fn float_constants_reach_naga_bit_exact() {
    // Each `floats` constant is written as a WGSL literal; naga must read back the very f32 Rust holds.
    let mut n = 0;
    for spec in all_shaders() {
        let module = spec.validate(&spec.resolve(&[]).unwrap()).unwrap();
        for (name, v) in spec.floats {
            let (_, c) = module
                .constants
                .iter()
                .find(|(_, c)| c.name.as_deref() == Some(*name))
                .unwrap_or_else(|| panic!("{}: no constant {name}", spec.name));
            match module.global_expressions[c.init] {
                naga::Expression::Literal(naga::Literal::F32(got)) => assert_eq!(
                    got.to_bits(),
                    v.to_bits(),
                    "{}: {name} = {v} reads back as {got}",
                    spec.name
                ),
                ref e => panic!("{}: {name} is {e:?}, not an f32 literal", spec.name),
            }
            n += 1;
        }
    }
    assert!(n > 0);
    for v in [
        0.2f32,
        -0.75,
        1.0 / 255.0,
        1e-12,
        f32::MAX,
        f32::MIN_POSITIVE,
        0.1,
    ] {
        let src = format!("const X: f32 = {};", tg_gpu::gpu::registry::f32_literal(v));
        let m = naga::front::wgsl::parse_str(&src).unwrap();
        let c = m.constants.iter().next().unwrap().1;
        assert!(
            matches!(m.global_expressions[c.init], naga::Expression::Literal(naga::Literal::F32(g)) if g.to_bits() == v.to_bits()),
            "{src}"
        );
    }
}

/// How often `name` occurs in `src` as a whole identifier (so a constant `R` is not "used" by `Rgb` or `ROWS`).
fn identifier_uses(src: &str, name: &str) -> usize {
    let ident = |c: char| c.is_ascii_alphanumeric() || c == '_';
    src.split(|c: char| !ident(c))
        .filter(|w| *w == name)
        .count()
}

#[test]
fn identifier_uses_matches_whole_words_only() {
    assert_eq!(identifier_uses("let x = R + ROWS * R_2 + rR;", "R"), 1);
    assert_eq!(identifier_uses("a[D]; f(D,D)", "D"), 3);
    assert_eq!(identifier_uses("Vec V_", "V"), 0);
}

#[test]
fn params_structs_match_the_wgsl_layout() {
    // Every shader's uniform `Params`, laid out by naga, against the Rust struct its ShaderSpec names: the same
    // size (so the host can neither leave a tail unwritten nor write past it), and member for member the same
    // name (exactly), offset and type (u32 / i32 / f32, vecN, array of vecN).
    let mut bad = Vec::new();
    for spec in all_shaders() {
        let module = spec.validate(&spec.resolve(&[]).unwrap()).unwrap();
        let Some(u) = tg_gpu::gpu::registry::reflect_uniform(&module) else {
            bad.push(format!("{}: no uniform Params at binding 0", spec.name));
            continue;
        };
        let wrong = spec.params.mismatches(&u);
        if !wrong.is_empty() {
            bad.push(format!(
                "{} (Rust {}): {}",
                spec.name,
                spec.params.rust_type,
                wrong.join(", ")
            ));
        }
    }
    assert!(bad.is_empty(), "Params layouts differ:\n{}", bad.join("\n"));
}

/// A test-only WGSL `Params` and Rust structs that should and should not match it.
const PROBE_WGSL: &str =
    "struct Params { n: u32, scale: f32, lo: vec2<i32>, rows: array<vec4<f32>, 2>, }
@group(0) @binding(0) var<uniform> p: Params;
@compute @workgroup_size(1) fn main() { _ = p.n; }";

#[repr(C)]
#[derive(Clone, Copy)]
struct ProbeRight {
    n: u32,
    scale: f32,
    lo: [i32; 2],
    rows: [[f32; 4]; 2],
}

#[repr(C)]
#[derive(Clone, Copy)]
struct ProbeWrongType {
    n: u32,
    scale: u32,
    lo: [i32; 2],
    rows: [[f32; 4]; 2],
}

#[repr(C)]
#[derive(Clone, Copy)]
struct ProbeWrongVector {
    n: u32,
    scale: f32,
    lo: [u32; 2],
    rows: [[f32; 4]; 2],
}

#[repr(C)]
#[derive(Clone, Copy)]
struct ProbePrefix {
    n: u32,
    scale: f32,
    l: [i32; 2],
    rows: [[f32; 4]; 2],
}

#[test]
fn params_check_refuses_a_wrong_type_or_name() {
    use tg_gpu::gpu::ParamsLayout;
    use tg_gpu::params_layout;
    let module = naga::front::wgsl::parse_str(PROBE_WGSL).unwrap();
    let u = tg_gpu::gpu::registry::reflect_uniform(&module).unwrap();
    // Layouts are built in const context, as a `Shader` static builds them.
    const RIGHT: ParamsLayout = params_layout!(ProbeRight { n, scale, lo, rows });
    const WRONG_TYPE: ParamsLayout = params_layout!(ProbeWrongType { n, scale, lo, rows });
    const WRONG_VECTOR: ParamsLayout = params_layout!(ProbeWrongVector { n, scale, lo, rows });
    const PREFIX: ParamsLayout = params_layout!(ProbePrefix { n, scale, l, rows });
    const SHORT: ParamsLayout = params_layout!(ProbeRight { n, scale, lo });
    assert_eq!(RIGHT.mismatches(&u), Vec::<String>::new());
    // Same size and offsets, one member of another type: refused.
    let wrong = WRONG_TYPE.mismatches(&u);
    assert!(
        wrong.len() == 1 && wrong[0].contains("`scale`: WGSL type"),
        "{wrong:?}"
    );
    let wrong = WRONG_VECTOR.mismatches(&u);
    assert!(
        wrong.len() == 1 && wrong[0].contains("`lo`: WGSL type"),
        "{wrong:?}"
    );
    // A name that is only a prefix of the WGSL one: refused.
    let wrong = PREFIX.mismatches(&u);
    assert!(
        wrong.len() == 1 && wrong[0].contains("WGSL `lo`, Rust `l`"),
        "{wrong:?}"
    );
    // A missing field: refused.
    assert!(!SHORT.mismatches(&u).is_empty());
}

#[test]
fn unknown_constant_override_is_an_error() {
    let spec = all_shaders()[0];
    assert!(spec.resolve(&[("NO_SUCH_CONST", 1)]).is_err());
}

#[test]
fn every_include_snippet_is_registered_and_act_codes_match() {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/shaders/lib");
    for e in std::fs::read_dir(dir).unwrap().filter_map(|e| e.ok()) {
        let name = e.file_name().to_string_lossy().to_string();
        let src = std::fs::read_to_string(e.path()).unwrap();
        assert!(
            tg_gpu::gpu::registry::INCLUDES
                .iter()
                .any(|(n, s)| *n == name && *s == src),
            "shaders/lib/{name} is not in registry::INCLUDES"
        );
    }
    // The activation codes in shaders/lib/activation.wgsl are `ops::matmul::Act`'s discriminants.
    use tg_gpu::ops::matmul::Act;
    let act = tg_gpu::gpu::registry::INCLUDES
        .iter()
        .find(|(n, _)| *n == "activation.wgsl")
        .unwrap()
        .1;
    for (code, needle) in [
        (Act::Gelu as u32, "erf_f"),
        (Act::Silu as u32, "exp(-v)"),
        (Act::Relu as u32, "max(v, 0.0)"),
    ] {
        let case = format!("case {code}u:");
        let line = act
            .lines()
            .find(|l| l.contains(&case))
            .unwrap_or_else(|| panic!("no `{case}`"));
        assert!(
            line.contains(needle),
            "{case} should compute {needle}: {line}"
        );
    }
}

#[test]
fn preprocessor_unrolls_and_selects_with_host_constants() {
    use tg_gpu::gpu::registry::preprocess;
    let src = "#unroll i R\n#unroll j 2\nlet v{i}_{j} = {i}u + {j}u;\n#end\n#end\n\
               #if F\nyes{R}\n#else\n#unroll k R\nno{k}\n#end\n#end\n#if G\ng\n#end\n#unroll k\nbad\n";
    for f in [0, 1] {
        let got = preprocess(src, &[("R", 3), ("F", f), ("G", 0)]);
        let mut want: Vec<String> = (0..3)
            .flat_map(|i| (0..2).map(move |j| format!("let v{i}_{j} = {i}u + {j}u;")))
            .collect();
        if f == 1 {
            want.push("yes{R}".into());
        } else {
            want.extend((0..3).map(|k| format!("no{k}")));
        }
        // A block without a count or an #end is left as written, for naga to report with its line.
        want.extend(["#unroll k".to_string(), "bad".to_string()]);
        assert_eq!(got, want, "F = {f}");
    }
    // Includes are pasted before blocks expand.
    let got = preprocess("#unroll i 2\n#include \"matmul_params.wgsl\"\n#end\n", &[]);
    assert_eq!(
        got.iter()
            .filter(|l| l.starts_with("struct Params"))
            .count(),
        2
    );
}
