use super::*;

/// `pickle.dumps({'args': argparse.Namespace(data='softcorridor', m=32, nTh=2,
/// alph=[100.0, 10000.0, 300.0, 0.02, 0.02, 0.02], nt=20, nt_val=32, var0=1.0, n_train=1024,
/// resume=None, gpu=0, lr=0.01), 'state_dict': {}}, protocol=P)`, written by CPython 3.11.
const PROTOCOL_0: &[u8] = b"(dp0\nVargs\np1\nccopy_reg\n_reconstructor\np2\n(cargparse\nNamespace\np3\nc__builtin__\nobject\np4\nNtp5\nRp6\n(dp7\nVdata\np8\nVsoftcorridor\np9\nsVm\np10\nI32\nsVnTh\np11\nI2\nsValph\np12\n(lp13\nF100.0\naF10000.0\naF300.0\naF0.02\naF0.02\naF0.02\nasVnt\np14\nI20\nsVnt_val\np15\nI32\nsVvar0\np16\nF1.0\nsVn_train\np17\nI1024\nsVresume\np18\nNsVgpu\np19\nI0\nsVlr\np20\nF0.01\nsbsVstate_dict\np21\n(dp22\ns.";
const PROTOCOL_2: &[u8] = b"\x80\x02}q\x00(X\x04\x00\x00\x00argsq\x01cargparse\nNamespace\nq\x02)\x81q\x03}q\x04(X\x04\x00\x00\x00dataq\x05X\x0c\x00\x00\x00softcorridorq\x06X\x01\x00\x00\x00mq\x07K X\x03\x00\x00\x00nThq\x08K\x02X\x04\x00\x00\x00alphq\t]q\n(G@Y\x00\x00\x00\x00\x00\x00G@\xc3\x88\x00\x00\x00\x00\x00G@r\xc0\x00\x00\x00\x00\x00G?\x94z\xe1G\xae\x14{G?\x94z\xe1G\xae\x14{G?\x94z\xe1G\xae\x14{eX\x02\x00\x00\x00ntq\x0bK\x14X\x06\x00\x00\x00nt_valq\x0cK X\x04\x00\x00\x00var0q\rG?\xf0\x00\x00\x00\x00\x00\x00X\x07\x00\x00\x00n_trainq\x0eM\x00\x04X\x06\x00\x00\x00resumeq\x0fNX\x03\x00\x00\x00gpuq\x10K\x00X\x02\x00\x00\x00lrq\x11G?\x84z\xe1G\xae\x14{ubX\n\x00\x00\x00state_dictq\x12}q\x13u.";
const PROTOCOL_4: &[u8] = b"\x80\x04\x95\xf0\x00\x00\x00\x00\x00\x00\x00}\x94(\x8c\x04args\x94\x8c\x08argparse\x94\x8c\tNamespace\x94\x93\x94)\x81\x94}\x94(\x8c\x04data\x94\x8c\x0csoftcorridor\x94\x8c\x01m\x94K \x8c\x03nTh\x94K\x02\x8c\x04alph\x94]\x94(G@Y\x00\x00\x00\x00\x00\x00G@\xc3\x88\x00\x00\x00\x00\x00G@r\xc0\x00\x00\x00\x00\x00G?\x94z\xe1G\xae\x14{G?\x94z\xe1G\xae\x14{G?\x94z\xe1G\xae\x14{e\x8c\x02nt\x94K\x14\x8c\x06nt_val\x94K \x8c\x04var0\x94G?\xf0\x00\x00\x00\x00\x00\x00\x8c\x07n_train\x94M\x00\x04\x8c\x06resume\x94N\x8c\x03gpu\x94K\x00\x8c\x02lr\x94G?\x84z\xe1G\xae\x14{ub\x8c\nstate_dict\x94}\x94u.";
/// `pickle.dumps({'args': vars(args)}, protocol=2)` with the same args.
const ARGS_AS_DICT: &[u8] = b"\x80\x02}q\x00X\x04\x00\x00\x00argsq\x01}q\x02(X\x04\x00\x00\x00dataq\x03X\x0c\x00\x00\x00softcorridorq\x04X\x01\x00\x00\x00mq\x05K X\x03\x00\x00\x00nThq\x06K\x02X\x04\x00\x00\x00alphq\x07]q\x08(G@Y\x00\x00\x00\x00\x00\x00G@\xc3\x88\x00\x00\x00\x00\x00G@r\xc0\x00\x00\x00\x00\x00G?\x94z\xe1G\xae\x14{G?\x94z\xe1G\xae\x14{G?\x94z\xe1G\xae\x14{eX\x02\x00\x00\x00ntq\tK\x14X\x06\x00\x00\x00nt_valq\nK X\x04\x00\x00\x00var0q\x0bG?\xf0\x00\x00\x00\x00\x00\x00X\x07\x00\x00\x00n_trainq\x0cM\x00\x04X\x06\x00\x00\x00resumeq\rNX\x03\x00\x00\x00gpuq\x0eK\x00X\x02\x00\x00\x00lrq\x0fG?\x84z\xe1G\xae\x14{us.";
/// `pickle.dumps({'state_dict': {}}, protocol=2)`.
const NO_ARGS: &[u8] = b"\x80\x02}q\x00X\n\x00\x00\x00state_dictq\x01}q\x02s.";

/// The metadata of the reference's `softcorridor.safetensors`, which holds the same args.
fn expected() -> BTreeMap<String, String> {
    [
        ("data", "softcorridor"),
        ("m", "32"),
        ("nTh", "2"),
        ("alph", "[100.0, 10000.0, 300.0, 0.02, 0.02, 0.02]"),
        ("nt", "20"),
        ("nt_val", "32"),
        ("var0", "1.0"),
        ("n_train", "1024"),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v.to_string()))
    .collect()
}

#[test]
fn reads_namespace_in_every_protocol() {
    for (protocol, bytes) in [(0, PROTOCOL_0), (2, PROTOCOL_2), (4, PROTOCOL_4)] {
        let settings = settings_from_pickle(bytes)
            .unwrap_or_else(|e| panic!("protocol {protocol}: {e}"))
            .unwrap_or_else(|| panic!("protocol {protocol}: no args"));
        assert_eq!(settings, expected(), "protocol {protocol}");
    }
}

#[test]
fn reads_args_saved_as_a_dict() {
    assert_eq!(settings_from_pickle(ARGS_AS_DICT), Ok(Some(expected())));
}

#[test]
fn no_args_is_none() {
    assert_eq!(settings_from_pickle(NO_ARGS), Ok(None));
}

#[test]
fn refuses_truncated_and_foreign_input() {
    let cut = &PROTOCOL_2[..PROTOCOL_2.len() / 2];
    let err = settings_from_pickle(cut).unwrap_err();
    assert!(err.contains("ends early"), "{err}");
    let err = settings_from_pickle(b"\x01hello").unwrap_err();
    assert!(
        err.contains("at byte 0: unsupported pickle opcode 0x01"),
        "{err}"
    );
    let err = settings_from_pickle(b"hello").unwrap_err();
    assert!(err.contains("memo index 101 is not set"), "{err}");
    // A list at the root: `pickle.dumps([1], protocol=2)`.
    let err = settings_from_pickle(b"\x80\x02]q\x00K\x01a.").unwrap_err();
    assert!(err.contains("not a dict"), "{err}");
}

#[test]
fn refuses_deep_nesting() {
    // `()` wrapped in 10 000 one-tuples.
    let mut bytes = b"\x80\x02)".to_vec();
    bytes.extend(std::iter::repeat_n(0x85, 10_000));
    bytes.push(b'.');
    let err = settings_from_pickle(&bytes).unwrap_err();
    assert!(err.contains("nest deeper"), "{err}");
}

#[test]
fn refuses_memo_doubling() {
    // x = 'a' * 1000; then 60 times x = (x, x): 2⁶⁰ strings if copies were made freely.
    let mut bytes = b"\x80\x02X\xe8\x03\x00\x00".to_vec();
    bytes.extend(std::iter::repeat_n(b'a', 1000));
    bytes.extend(b"q\x00");
    for _ in 0..60 {
        bytes.extend(b"0h\x00h\x00\x86q\x00");
    }
    bytes.push(b'.');
    let err = settings_from_pickle(&bytes).unwrap_err();
    assert!(err.contains("too large"), "{err}");
}
