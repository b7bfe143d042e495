//! Device-free checks of every WGSL file: it is registered, it parses and validates with naga under its default
//! constants, and every host constant it declares is used (so the Rust and WGSL sides cannot silently drift).

use tg_gpu::ops::ALL_SHADERS;

#[test]
fn every_shader_validates_with_naga() {
    for spec in ALL_SHADERS {
        let consts = spec.resolve(&[]).unwrap();
        spec.validate(&consts).unwrap_or_else(|e| panic!("{e}"));
        let slots =
            tg_gpu::gpu::registry::reflect_slots(spec.name, &spec.validate(&consts).unwrap());
        assert!(slots.is_ok(), "{}: {:?}", spec.name, slots.err());
    }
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
        let n = ALL_SHADERS.iter().filter(|s| s.source == src).count();
        assert_eq!(
            n, 1,
            "shaders/{f} is registered {n} times in tg_gpu::ops::ALL_SHADERS"
        );
    }
    assert_eq!(
        files.len(),
        ALL_SHADERS.len(),
        "ALL_SHADERS lists a shader that is not a file in shaders/"
    );
}

#[test]
fn host_constants_are_used_and_not_redeclared() {
    for spec in ALL_SHADERS {
        for (name, _) in spec.consts {
            let uses = spec.source.matches(name).count();
            assert!(
                uses > 0,
                "{}: host constant {name} is never used",
                spec.name
            );
            assert!(
                !spec.source.contains(&format!("const {name}:"))
                    && !spec.source.contains(&format!("const {name} ")),
                "{}: {name} is declared in WGSL too; it must come from Rust only",
                spec.name
            );
        }
    }
}

#[test]
fn unknown_constant_override_is_an_error() {
    let spec = ALL_SHADERS[0];
    assert!(spec.resolve(&[("NO_SUCH_CONST", 1)]).is_err());
}
