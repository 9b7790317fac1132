//! docs/eha_daq.h, the header a DAQ firmware includes, against the io station's protocol: a C
//! program built from it encodes frames byte for byte as `protocol` does, and decodes and
//! rejects what `protocol` encodes. Needs a C compiler (`$CC` or `cc`; Rust on Linux links
//! with one).

use std::path::PathBuf;
use std::process::Command;

use eha_io::protocol::{InputFrame, OutputFrame, outputs, status};

const PROGRAM: &str = r#"
#include "eha_daq.h"
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static void hex(const uint8_t *b, size_t n) {
    size_t i;
    for (i = 0; i < n; i++) printf("%02x", b[i]);
    printf("\n");
}

int main(int argc, char **argv) {
    eha_input_frame in = {123456u, 9876543210ull, {1, -2, 30000, -32768, 32767, 0, -7},
                          EHA_STATUS_ADC_OK | EHA_STATUS_DUMP_ON};
    eha_output_frame out = {77u, -12345, EHA_OUT_DUMP_ENABLE};
    uint8_t b[EHA_INPUT_LEN], o[EHA_OUTPUT_LEN], buf[256];
    int a;
    eha_encode_input(&in, b);
    hex(b, sizeof b);
    eha_encode_output(&out, o);
    hex(o, sizeof o);
    for (a = 1; a < argc; a++) {
        size_t n = strlen(argv[a]) / 2, i;
        eha_output_frame f;
        int rc;
        for (i = 0; i < n && i < sizeof buf; i++) {
            char byte[3] = {argv[a][2 * i], argv[a][2 * i + 1], 0};
            buf[i] = (uint8_t)strtoul(byte, NULL, 16);
        }
        rc = eha_decode_output(buf, n, &f);
        if (rc != EHA_OK) printf("error %d\n", rc);
        else printf("%u %d %u\n", f.seq, f.dac, f.outputs);
    }
    return 0;
}
"#;

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

#[test]
fn the_c_header_speaks_the_protocol() {
    let docs = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../docs");
    let dir = std::env::temp_dir().join(format!("eha-c-header-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let src = dir.join("check.c");
    let exe = dir.join("check");
    std::fs::write(&src, PROGRAM).unwrap();
    let cc = std::env::var("CC").unwrap_or_else(|_| "cc".into());
    let built = Command::new(&cc)
        .args(["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-I"])
        .arg(&docs)
        .arg(&src)
        .arg("-o")
        .arg(&exe)
        .output()
        .unwrap_or_else(|e| panic!("no C compiler `{cc}` (set CC): {e}"));
    assert!(
        built.status.success(),
        "{}",
        String::from_utf8_lossy(&built.stderr)
    );

    let good = OutputFrame {
        seq: 4_000_000_000,
        dac: -32_768,
        outputs: outputs::DUMP_ENABLE,
    }
    .encode();
    let mut bad_crc = good;
    bad_crc[13] ^= 4;
    let mut version = good;
    version[4] = 2;
    let run = Command::new(&exe)
        .arg(hex(&good))
        .arg(hex(&bad_crc))
        .arg(hex(&version))
        .arg(hex(&good[..23]))
        .arg(hex(&InputFrame::default().encode()))
        .output()
        .unwrap();
    assert!(run.status.success());
    let text = String::from_utf8(run.stdout).unwrap();
    let lines: Vec<&str> = text.lines().collect();

    let input = InputFrame {
        seq: 123_456,
        t_ns: 9_876_543_210,
        counts: [1, -2, 30_000, -32_768, 32_767, 0, -7],
        status: status::ADC_OK | status::DUMP_ON,
    };
    let output = OutputFrame {
        seq: 77,
        dac: -12_345,
        outputs: outputs::DUMP_ENABLE,
    };
    assert_eq!(lines[0], hex(&input.encode()), "input frame");
    assert_eq!(lines[1], hex(&output.encode()), "output frame");
    assert_eq!(lines[2], "4000000000 -32768 1");
    assert_eq!(lines[3], "error -5", "bad CRC");
    assert_eq!(lines[4], "error -4", "other version");
    assert_eq!(lines[5], "error -1", "short");
    assert_eq!(
        lines[6], "error -2",
        "an input frame is too long for an output frame"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
