//! docs/messages.md, generated from the declarations: every topic the rig's stages exchange,
//! its service and how it is built, and every field with its offset, type and unit, so that a
//! stage in another language (iceoryx2's C, C++ or Python bindings) can take part. A test
//! keeps the file equal to what this writes (`eha messages > docs/messages.md` renews it).

use std::fmt::Write;

use eha_msg::{
    Block, BridgeSample, ChannelNames, ChannelSample, CommandSample, ControlSample, Field,
    FieldKind, Message, Payload, SensorSample, StageSample, StatusSample, TelemetrySample,
    TruthSample, TuneReply, TuneRequest, TuningSample,
};

use crate::{LAYOUT_KEY, MAX_NODES, MAX_PUBLISHERS, MAX_SUBSCRIBERS, NEWEST};

/// Who writes a topic, who reads it, and how.
struct Topic {
    kind: &'static str,
    writer: &'static str,
    readers: &'static str,
}

/// The reference, as Markdown.
pub fn markdown() -> String {
    let mut out = String::new();
    header(&mut out);
    message::<SensorSample>(
        &mut out,
        Topic {
            kind: "blackboard",
            writer: "station",
            readers: "controller (the newest sample)",
        },
    );
    message::<CommandSample>(&mut out, queue("controller", "station"));
    message::<TelemetrySample>(
        &mut out,
        Topic {
            kind: "blocks only",
            writer: "controller",
            readers: "recorder, viewer",
        },
    );
    message::<ChannelSample>(
        &mut out,
        Topic {
            kind: "blocks only",
            writer: "a controller with channels of its own (`channels/names` names them)",
            readers: "recorder, viewer",
        },
    );
    message::<TruthSample>(
        &mut out,
        Topic {
            kind: "blocks only",
            writer: "the emulator station",
            readers: "recorder, viewer",
        },
    );
    message::<StatusSample>(
        &mut out,
        queue("station, about every 10 ms", "eha status, recorder, viewer"),
    );
    message::<BridgeSample>(&mut out, queue("bridge, about every 200 ms", "eha status"));
    message::<ControlSample>(
        &mut out,
        queue("the launcher, eha reset, bridge", "station"),
    );
    message::<TuningSample>(&mut out, queue("controller", "recorder, viewer"));
    blocks(&mut out);
    by_hand(&mut out);
    out
}

fn queue(writer: &'static str, readers: &'static str) -> Topic {
    Topic {
        kind: "publish-subscribe",
        writer,
        readers,
    }
}

fn header(out: &mut String) {
    let _ = write!(
        out,
        "# Messages

Every sample the rig's stages exchange, generated from the declarations in
`msg/src/samples.rs` (`eha messages` writes this file; a test keeps the two equal). All are
`#[repr(C)]`, little-endian, without padding surprises: the offsets below are the layout.
Units are SI.

**Services.** A topic's iceoryx2 service is `eha/<rig-id>/<topic>` (the rig id is `rig.id`
of the rig file, or `--rig-id`), with the payload type name given below. Every service carries
the attribute `{LAYOUT_KEY}` = `<type name> size=<bytes> align=<bytes> fp=<fingerprint>`:
a port opens it with that attribute required, so two builds with different layouts refuse to
connect. Publish-subscribe services are built with at most {MAX_PUBLISHERS} publishers,
{MAX_SUBSCRIBERS} subscribers and {MAX_NODES} nodes, history 0, subscriber buffers of up to
the topic's queue, at most 2 borrowed samples and safe overflow off (iceoryx2 takes these as
minimums; a port that asks for more is refused). `sensor` is a blackboard with one entry, key
`{NEWEST}u64`, holding the newest sample (at most {MAX_SUBSCRIBERS} readers). A topic whose
readers can block has an event service `eha/<rig-id>/<topic>/event`, notified on every send.

**Blocks.** The log's readers take up to {block} consecutive samples at a time on
`eha/<rig-id>/<topic>/block`: `len: u64` (rows in use) at offset 0, then `rows`, an array of
{block} samples of the topic from offset 8.

**Over Zenoh.** The bridge (`eha bridge`, `[bridge]` of the rig file) puts the blocks of
`sensor`, `command`, `telemetry`, `channels` and `truth`, and the samples of `status`,
`tuning`, `stages`, `channels/names` and `bridge`, on Zenoh key expressions named as the
services above (`eha/<rig-id>/sensor/block`, ...). A payload is the sample's bytes in the
layout below; its attachment is the bridge's pass number (`u64`, little-endian) followed by
the layout as UTF-8, `<type name> (<size> bytes, fingerprint <16 hex digits>)`, which a reader
compares with its own before it reads the bytes. The bridge reads the bus in passes, each
topic in turn: a reader that has seen pass k + 1 begin has had all of pass k. The queryables
`eha/<rig-id>/tune` and `eha/<rig-id>/reset` take a `TuneRequest` (attachment: pass 0 and its
layout) and answer a `TuneReply` the same way, or an error text.
",
        block = eha_msg::BLOCK,
    );
}

fn kind_name(kind: FieldKind) -> &'static str {
    match kind {
        FieldKind::U64 => "u64",
        FieldKind::U32 => "u32",
        FieldKind::F64 => "f64",
    }
}

/// The text of `doc = "..."` attributes as `stringify!` gave them (doc comments come out as
/// raw strings, `doc = r" text"`), joined into one line.
pub fn doc_text(raw: &str) -> String {
    // `stringify!` breaks long attributes into lines.
    raw.replace('\n', " ")
        .split("doc = ")
        .skip(1)
        .map(|p| {
            let p = p.trim();
            let p = p.strip_prefix('r').unwrap_or(p).trim_matches('#');
            p.strip_prefix('"')
                .and_then(|p| p.strip_suffix('"'))
                .unwrap_or(p)
                .trim()
                .to_string()
        })
        .filter(|s| !s.is_empty())
        .collect::<Vec<_>>()
        .join(" ")
}

fn message<M: Message>(out: &mut String, t: Topic) {
    let _ = write!(
        out,
        "
## `{topic}`

{doc}

- service `eha/<rig-id>/{topic}`, {kind}; written by {writer}, read by {readers}
- type name `{tn}`, {size} bytes, alignment {align}, fingerprint `{fp:016x}`
- its blocks: `{bt}` on `eha/<rig-id>/{btopic}`, {bsize} bytes, fingerprint `{bfp:016x}`

| field | offset | type | unit | meaning |
| --- | --- | --- | --- | --- |
",
        topic = M::TOPIC,
        doc = doc_text(M::DOC),
        kind = t.kind,
        writer = t.writer,
        readers = t.readers,
        tn = M::TYPE_NAME,
        size = std::mem::size_of::<M>(),
        align = std::mem::align_of::<M>(),
        fp = M::fingerprint(),
        bt = M::BLOCK_TYPE_NAME,
        btopic = M::BLOCK_TOPIC,
        bsize = std::mem::size_of::<Block<M>>(),
        bfp = Block::<M>::fingerprint(),
    );
    // A doc comment above several fields speaks for all of them.
    let mut last = String::new();
    for f in M::FIELDS {
        let doc = match doc_text(f.doc) {
            d if d.is_empty() && !last.is_empty() => "as above".to_string(),
            d => {
                last.clone_from(&d);
                d
            }
        };
        row(out, f, &doc);
    }
}

fn row(out: &mut String, f: &Field, doc: &str) {
    let _ = writeln!(
        out,
        "| `{}` | {} | {} | {} | {} |",
        f.name,
        f.offset,
        kind_name(f.kind),
        f.unit,
        doc.replace('|', "\\|")
    );
}

fn blocks(out: &mut String) {
    let _ = write!(
        out,
        "
## The log's blocks

| service | written by | type name |
| --- | --- | --- |
| `eha/<rig-id>/{}` | station | `{}` |
| `eha/<rig-id>/{}` | station | `{}` |
| `eha/<rig-id>/{}` | the emulator station | `{}` |
| `eha/<rig-id>/{}` | controller | `{}` |
| `eha/<rig-id>/{}` | a controller with channels of its own | `{}` |
",
        SensorSample::BLOCK_TOPIC,
        SensorSample::BLOCK_TYPE_NAME,
        CommandSample::BLOCK_TOPIC,
        CommandSample::BLOCK_TYPE_NAME,
        TruthSample::BLOCK_TOPIC,
        TruthSample::BLOCK_TYPE_NAME,
        TelemetrySample::BLOCK_TOPIC,
        TelemetrySample::BLOCK_TYPE_NAME,
        ChannelSample::BLOCK_TOPIC,
        ChannelSample::BLOCK_TYPE_NAME,
    );
}

/// The payloads declared by hand: the launcher's stage report, the channel declaration and
/// the tuning service.
fn by_hand(out: &mut String) {
    use std::mem::{offset_of, size_of};
    let codes = eha_msg::Stage::ALL
        .iter()
        .map(|s| format!("{} {}", s.code(), s.name()))
        .collect::<Vec<_>>()
        .join(", ");
    let states = eha_msg::stage_states::NAMES
        .iter()
        .enumerate()
        .map(|(k, n)| format!("{k} {n}"))
        .collect::<Vec<_>>()
        .join(", ");
    let _ = write!(
        out,
        "
## `stages`

One stage as the launcher supervises it, about every 200 ms (`eha status`). Publish-subscribe,
type name `{}`, {} bytes, fingerprint `{:016x}`.

| field | offset | type | meaning |
| --- | --- | --- | --- |
| `seq` | {} | u64 | the launcher's report number |
| `stage` | {} | u32 | the stage's code: {codes} |
| `pid` | {} | u32 | |
| `state` | {} | u32 | {states} |
| `restarts` | {} | u32 | |
| `name_len` | {} | u32 | bytes of `name` in use |
| `name` | {} | [u8; {}] | the stage's name (an observer's own), UTF-8 |
",
        StageSample::TYPE_NAME,
        size_of::<StageSample>(),
        StageSample::fingerprint(),
        offset_of!(StageSample, seq),
        offset_of!(StageSample, stage),
        offset_of!(StageSample, pid),
        offset_of!(StageSample, state),
        offset_of!(StageSample, restarts),
        offset_of!(StageSample, name_len),
        offset_of!(StageSample, name),
        eha_msg::STAGE_NAME,
    );
    let _ = write!(
        out,
        "
## `{topic}`

The names and units of a controller's own channels, declared once before its first command:
a blackboard like `sensor` (one entry, key `{NEWEST}u64`) on `eha/<rig-id>/{topic}`, type name
`{tn}`, {size} bytes, fingerprint `{fp:016x}`. Channel k is `c<k>` of `channels` and the log's
column `telemetry.<name>`. A name is `[a-z_][a-z0-9_]*`, at most {name} bytes, not a field of
`telemetry`; a unit is at most {unit} bytes.

| field | offset | type | meaning |
| --- | --- | --- | --- |
| `seq` | {} | u64 | which declaration this is: a fresh number for each (0: none yet) |
| `count` | {} | u32 | channels declared, at most {channels} |
| `len` | {} | u32 | bytes of `text` in use |
| `text` | {} | [u8; {text}] | one line per channel, `name<TAB>unit`, UTF-8 |
",
        offset_of!(ChannelNames, seq),
        offset_of!(ChannelNames, count),
        offset_of!(ChannelNames, len),
        offset_of!(ChannelNames, text),
        topic = ChannelNames::TOPIC,
        tn = ChannelNames::TYPE_NAME,
        size = size_of::<ChannelNames>(),
        fp = ChannelNames::fingerprint(),
        name = eha_msg::CHANNEL_NAME,
        unit = eha_msg::CHANNEL_UNIT,
        channels = eha_msg::CHANNELS,
        text = eha_msg::CHANNEL_TEXT,
    );
    let t = eha_msg::TUNE_TEXT;
    let _ = write!(
        out,
        "
## `tune`

Request-response service `eha/<rig-id>/tune` (`eha set`, `eha get`), served by the controller;
at most 1 server, 4 clients, 1 active request per client.

| payload | field | offset | type | meaning |
| --- | --- | --- | --- | --- |
| request `eha::TuneRequest/1`, {} bytes | `op` | {} | u32 | 0 get, 1 set |
| | `len` | {} | u32 | bytes of `text` in use |
| | `text` | {} | [u8; {t}] | `KEY=VALUE` lines of a set |
| response `eha::TuneReply/1`, {} bytes | `ok` | {} | u32 | 1 applied (or read), 0 refused |
| | `len` | {} | u32 | bytes of `text` in use |
| | `tick` | {} | u64 | the first tick computed with the settings |
| | `text` | {} | [u8; {t}] | the settings as `key = value` lines, or the reason of a refusal |
",
        size_of::<TuneRequest>(),
        offset_of!(TuneRequest, op),
        offset_of!(TuneRequest, len),
        offset_of!(TuneRequest, text),
        size_of::<TuneReply>(),
        offset_of!(TuneReply, ok),
        offset_of!(TuneReply, len),
        offset_of!(TuneReply, tick),
        offset_of!(TuneReply, text),
    );
}

#[cfg(test)]
mod tests {
    /// docs/messages.md is what the declarations say: renew it with `eha messages`.
    #[test]
    fn the_message_reference_is_the_declarations() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/messages.md");
        let file = std::fs::read_to_string(path).unwrap_or_default();
        assert!(
            file == super::markdown(),
            "docs/messages.md differs from the declarations: run `eha messages > docs/messages.md`"
        );
    }

    #[test]
    fn doc_comments_read_back_as_text() {
        // Doc comments reach the macro as raw strings; `stringify!` may break the line.
        let raw = concat!(
            stringify!(doc = r" Top and bottom chamber pressures, Pa."),
            "doc =\nr\" Second line.\""
        );
        assert_eq!(
            super::doc_text(raw),
            "Top and bottom chamber pressures, Pa. Second line."
        );
        assert_eq!(super::doc_text(""), "");
    }
}
