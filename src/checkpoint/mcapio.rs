//! MCAP files on disk: atomic writing (partial name, finish, fsync, rename) and a careful reader that
//! checks the footer, the summary CRC and every chunk's CRC, and never trusts a length it has not
//! bounded first.

use std::collections::BTreeMap;
use std::fs::{self, File};
use std::io::{self, BufWriter, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use mcap::records::{ChunkIndex, MessageHeader, op};
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
use mcap::sans_io::summary_reader::{SummaryReadEvent, SummaryReader, SummaryReaderOptions};
use mcap::{MAGIC, McapError, Summary};

use super::error::{CheckpointError, Unusable};
use crate::atomic_file;

/// Footer record (opcode, length, summary start, summary offset start, CRC) plus the end magic.
const FOOTER_AND_MAGIC: u64 = 1 + 8 + 8 + 8 + 4 + 8;

/// Chunk compression of a file being written.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Compression {
    /// Only tests write uncompressed files (which other tools may produce); the reader takes both.
    #[cfg_attr(not(test), allow(dead_code))]
    None,
    /// zstd at the given level.
    Zstd(u32),
}

/// An MCAP file being written under its partial name; dropped unfinished, it deletes itself.
pub struct McapOut {
    pub tmp: PathBuf,
    writer: Option<mcap::Writer<BufWriter<File>>>,
}

fn write_err(path: &Path, e: McapError) -> CheckpointError {
    match e {
        McapError::Io(e) => CheckpointError::io("write", path, e),
        other => CheckpointError::io("write", path, io::Error::other(other.to_string())),
    }
}

impl McapOut {
    /// Starts writing `tmp` (a partial name; see `atomic_file::partial_path`).
    pub fn create(tmp: PathBuf, compression: Compression) -> Result<Self, CheckpointError> {
        if let Some(dir) = tmp.parent().filter(|d| !d.as_os_str().is_empty()) {
            fs::create_dir_all(dir).map_err(|e| CheckpointError::io("create folder", dir, e))?;
        }
        let file = File::create(&tmp).map_err(|e| CheckpointError::io("create", &tmp, e))?;
        let (compression, level) = match compression {
            Compression::None => (None, 0),
            Compression::Zstd(level) => (Some(mcap::Compression::Zstd), level),
        };
        let options =
            mcap::WriteOptions::new().compression(compression).compression_level(level).library(
                format!("physsplat {} ({})", env!("CARGO_PKG_VERSION"), mcap::LIBRARY_IDENTIFIER),
            );
        let writer = options
            .create(BufWriter::with_capacity(1 << 20, file))
            .map_err(|e| write_err(&tmp, e))?;
        Ok(Self { tmp, writer: Some(writer) })
    }

    pub fn writer(&mut self) -> &mut mcap::Writer<BufWriter<File>> {
        self.writer.as_mut().expect("the writer lives until finish or drop")
    }

    /// Maps a writer error to one naming this file.
    pub fn err(&self, e: McapError) -> CheckpointError {
        write_err(&self.tmp, e)
    }

    /// Writes the summary and footer, fsyncs and renames to `path`.
    pub fn finish(mut self, path: &Path) -> Result<(), CheckpointError> {
        let mut writer = self.writer.take().expect("the writer lives until finish or drop");
        let result = (|| {
            writer.finish().map_err(|e| write_err(&self.tmp, e))?;
            let file = writer
                .into_inner()
                .into_inner()
                .map_err(|e| CheckpointError::io("write", &self.tmp, e.into_error()))?;
            file.sync_all().map_err(|e| CheckpointError::io("sync", &self.tmp, e))?;
            drop(file);
            atomic_file::commit(&self.tmp, path).map_err(|e| CheckpointError::io("rename", path, e))
        })();
        if result.is_err() {
            let _ = fs::remove_file(&self.tmp);
        }
        result
    }
}

impl Drop for McapOut {
    fn drop(&mut self) {
        if let Some(w) = self.writer.take() {
            // Unfinished: nothing under a final name refers to it, so it goes.
            drop(w);
            let _ = fs::remove_file(&self.tmp);
        }
    }
}

/// The IEEE CRC-32 MCAP uses (for the summary section, which the summary reader does not check).
fn crc32(data: &[u8]) -> u32 {
    const TABLE: [u32; 256] = {
        let mut t = [0u32; 256];
        let mut i = 0;
        while i < 256 {
            let mut c = i as u32;
            let mut k = 0;
            while k < 8 {
                c = if c & 1 != 0 { 0xEDB8_8320 ^ (c >> 1) } else { c >> 1 };
                k += 1;
            }
            t[i] = c;
            i += 1;
        }
        t
    };
    let mut c = !0u32;
    for &b in data {
        c = TABLE[((c ^ b as u32) & 0xff) as usize] ^ (c >> 8);
    }
    !c
}

fn mcap_reason(e: McapError) -> Unusable {
    match e {
        McapError::BadChunkCrc { .. } => Unusable::BadChecksum(format!("chunk: {e}")),
        McapError::BadDataCrc { .. } | McapError::BadSummaryCrc { .. } => {
            Unusable::BadChecksum(e.to_string())
        }
        McapError::BadAttachmentCrc { .. } => Unusable::BadChecksum(e.to_string()),
        // Our writer only makes valid zstd: a chunk that does not decompress is damaged.
        McapError::DecompressionError(_) | McapError::UnsupportedCompression(_) => {
            Unusable::BadChecksum(format!("chunk: {e}"))
        }
        McapError::Io(e) => Unusable::Unreadable(e.to_string()),
        McapError::UnexpectedEof => Unusable::Truncated,
        other => Unusable::Invalid(other.to_string()),
    }
}

fn io_reason(e: io::Error) -> Unusable {
    if e.kind() == io::ErrorKind::UnexpectedEof {
        Unusable::Truncated
    } else {
        Unusable::Unreadable(e.to_string())
    }
}

/// A finished MCAP file opened for reading through its summary.
pub struct McapIn {
    file: File,
    pub len: u64,
    pub summary: Summary,
}

impl McapIn {
    /// Opens `path` and checks what a finished file of ours has: both magics, a footer, a summary
    /// whose CRC matches, and chunk indexes that lie inside the data section.
    pub fn open(path: &Path) -> Result<Self, Unusable> {
        let mut file = File::open(path).map_err(|e| Unusable::Unreadable(e.to_string()))?;
        let len = file.metadata().map_err(|e| Unusable::Unreadable(e.to_string()))?.len();
        let mut head = [0u8; 8];
        if len < 8 {
            return Err(Unusable::Truncated);
        }
        file.read_exact(&mut head).map_err(io_reason)?;
        if head != MAGIC {
            return Err(Unusable::Invalid("it does not start with the MCAP magic".into()));
        }
        if len < 8 + FOOTER_AND_MAGIC {
            return Err(Unusable::Truncated);
        }
        let footer_at = len - FOOTER_AND_MAGIC;
        let mut tail = [0u8; FOOTER_AND_MAGIC as usize];
        read_at(&mut file, footer_at, &mut tail).map_err(io_reason)?;
        if tail[29..] != *MAGIC {
            return Err(Unusable::Truncated);
        }
        let le64 = |b: &[u8]| u64::from_le_bytes(b.try_into().unwrap_or([0; 8]));
        if tail[0] != op::FOOTER || le64(&tail[1..9]) != 20 {
            return Err(Unusable::Invalid("its footer record is damaged".into()));
        }
        let summary_start = le64(&tail[9..17]);
        let summary_crc = u32::from_le_bytes([tail[25], tail[26], tail[27], tail[28]]);
        if summary_start == 0 {
            return Err(Unusable::IndexMissing);
        }
        if summary_start < 8 || summary_start > footer_at {
            return Err(Unusable::Invalid("its footer points outside the file".into()));
        }
        if summary_crc == 0 {
            // Our writer always sets it; without it no index can be trusted.
            return Err(Unusable::Invalid("its summary has no CRC".into()));
        }
        let mut summary_bytes = vec![0u8; (footer_at - summary_start) as usize];
        read_at(&mut file, summary_start, &mut summary_bytes).map_err(io_reason)?;
        summary_bytes.extend_from_slice(&tail[..25]);
        let calculated = crc32(&summary_bytes);
        if calculated != summary_crc {
            return Err(Unusable::BadChecksum(format!(
                "summary CRC {calculated:08X}, footer says {summary_crc:08X}"
            )));
        }
        drop(summary_bytes);
        let summary = read_summary(&mut file, len)?.ok_or(Unusable::IndexMissing)?;
        if summary.chunk_indexes.is_empty() {
            return Err(Unusable::IndexMissing);
        }
        for c in &summary.chunk_indexes {
            let end = c.chunk_start_offset.checked_add(c.chunk_length);
            let inside = c.chunk_start_offset >= 8 && end.is_some_and(|e| e <= summary_start);
            if !inside || c.compressed_data_offset().is_err() {
                return Err(Unusable::Invalid("a chunk index points outside the data".into()));
            }
        }
        for m in &summary.metadata_indexes {
            if m.offset.checked_add(m.length).is_none_or(|e| e > summary_start) {
                return Err(Unusable::Invalid("a metadata index points outside the data".into()));
            }
        }
        for a in &summary.attachment_indexes {
            if a.offset.checked_add(a.length).is_none_or(|e| e > summary_start) {
                return Err(Unusable::Invalid(
                    "an attachment index points outside the data".into(),
                ));
            }
        }
        Ok(Self { file, len, summary })
    }

    /// The id of the channel on `topic`, with its schema's name and encoding.
    pub fn channel(&self, topic: &str) -> Option<(u16, String, String)> {
        let c = self.summary.channels.values().find(|c| c.topic == topic)?;
        let (name, enc) =
            c.schema.as_ref().map(|s| (s.name.clone(), s.encoding.clone())).unwrap_or_default();
        Some((c.id, name, enc))
    }

    fn read_record(&mut self, offset: u64, length: u64, opcode: u8) -> Result<Vec<u8>, Unusable> {
        if length < 9 || length > self.len {
            return Err(Unusable::Invalid("an index has a bad record length".into()));
        }
        let mut buf = vec![0u8; length as usize];
        read_at(&mut self.file, offset, &mut buf).map_err(io_reason)?;
        if buf[0] != opcode {
            return Err(Unusable::Invalid("an index does not point at the record it names".into()));
        }
        Ok(buf)
    }

    /// The metadata record `name`, if the file has one.
    pub fn metadata(&mut self, name: &str) -> Result<Option<BTreeMap<String, String>>, Unusable> {
        let Some(index) = self.summary.metadata_indexes.iter().find(|m| m.name == name).cloned()
        else {
            return Ok(None);
        };
        let buf = self.read_record(index.offset, index.length, op::METADATA)?;
        match mcap::parse_record(op::METADATA, &buf[9..]).map_err(mcap_reason)? {
            mcap::records::Record::Metadata(m) if m.name == name => Ok(Some(m.metadata)),
            _ => Err(Unusable::Invalid(format!("metadata `{name}` is damaged"))),
        }
    }

    /// The attachment `name` as (media type, bytes), if the file has one; its CRC is checked.
    pub fn attachment(&mut self, name: &str) -> Result<Option<(String, Vec<u8>)>, Unusable> {
        let Some(index) = self.summary.attachment_indexes.iter().find(|a| a.name == name).cloned()
        else {
            return Ok(None);
        };
        let buf = self.read_record(index.offset, index.length, op::ATTACHMENT)?;
        let record = mcap::parse_record(op::ATTACHMENT, &buf[9..]).map_err(mcap_reason)?;
        match record {
            mcap::records::Record::Attachment { header, data, crc } if header.name == name => {
                if crc != 0 {
                    // The CRC covers the record body before the CRC field.
                    let body = &buf[9..buf.len() - 4];
                    if crc32(body) != crc {
                        return Err(Unusable::BadChecksum(format!("attachment `{name}`")));
                    }
                }
                Ok(Some((header.media_type, data.into_owned())))
            }
            _ => Err(Unusable::Invalid(format!("attachment `{name}` is damaged"))),
        }
    }

    /// The messages of one chunk that `keep` selects, after checking the chunk's header against its
    /// index and its CRC over the whole decompressed content.
    pub fn chunk_messages(
        &mut self,
        index: &ChunkIndex,
        keep: impl Fn(&MessageHeader) -> bool,
    ) -> Result<Vec<(MessageHeader, Vec<u8>)>, Unusable> {
        let mut out = Vec::new();
        self.visit_chunk(index, |header, data| {
            if keep(header) {
                out.push((*header, data.to_vec()));
            }
        })?;
        Ok(out)
    }

    /// Calls `visit` with each message of one chunk, in place in the decompressed chunk (a frame
    /// is decoded without a copy of its bytes), after the checks of
    /// [`chunk_messages`](Self::chunk_messages).
    pub fn visit_chunk(
        &mut self,
        index: &ChunkIndex,
        mut visit: impl FnMut(&MessageHeader, &[u8]),
    ) -> Result<(), Unusable> {
        // The summary (CRC-checked) is the trusted source of sizes; the chunk header must agree.
        let mut head = [0u8; 9 + 32];
        if index.chunk_length < head.len() as u64 {
            return Err(Unusable::Invalid("a chunk index has a bad length".into()));
        }
        read_at(&mut self.file, index.chunk_start_offset, &mut head).map_err(io_reason)?;
        let le64 = |b: &[u8]| u64::from_le_bytes(b.try_into().unwrap_or([0; 8]));
        let agrees = head[0] == op::CHUNK
            && le64(&head[1..9]) == index.chunk_length - 9
            && le64(&head[25..33]) == index.uncompressed_size;
        if !agrees {
            return Err(Unusable::Invalid("a chunk does not match its index".into()));
        }
        let limit = index.chunk_length.max(index.uncompressed_size);
        let limit =
            usize::try_from(limit).map_err(|_| Unusable::Invalid("a chunk is too big".into()))?;
        let mut reader = LinearReader::new_with_options(
            LinearReaderOptions::default()
                .with_skip_start_magic(true)
                .with_skip_end_magic(true)
                .with_prevalidate_chunk_crcs(true)
                .with_record_length_limit(limit),
        );
        self.file.seek(SeekFrom::Start(index.chunk_start_offset)).map_err(io_reason)?;
        let mut remaining = index.chunk_length;
        while let Some(event) = reader.next_event() {
            match event.map_err(mcap_reason)? {
                LinearReadEvent::ReadRequest(n) => {
                    let n = (n as u64).min(remaining) as usize;
                    if n == 0 {
                        // The reader wants more than the chunk: the chunk is over.
                        reader.notify_read(0);
                        continue;
                    }
                    let buf = reader.insert(n);
                    self.file.read_exact(buf).map_err(io_reason)?;
                    reader.notify_read(n);
                    remaining -= n as u64;
                }
                LinearReadEvent::Record { opcode, data } => {
                    if opcode != op::MESSAGE {
                        continue;
                    }
                    match mcap::parse_record(opcode, data).map_err(mcap_reason)? {
                        mcap::records::Record::Message { header, data } => visit(&header, &data),
                        _ => return Err(Unusable::Invalid("a message record is damaged".into())),
                    }
                }
            }
        }
        if remaining != 0 {
            return Err(Unusable::Invalid("a chunk does not match its index".into()));
        }
        Ok(())
    }
}

fn read_at(file: &mut File, offset: u64, buf: &mut [u8]) -> io::Result<()> {
    file.seek(SeekFrom::Start(offset))?;
    file.read_exact(buf)
}

fn read_summary(file: &mut File, len: u64) -> Result<Option<Summary>, Unusable> {
    let mut reader = SummaryReader::new_with_options(
        SummaryReaderOptions::default().with_file_size(len).with_record_length_limit(len as usize),
    );
    while let Some(event) = reader.next_event() {
        match event.map_err(mcap_reason)? {
            SummaryReadEvent::ReadRequest(n) => {
                let got = file.read(reader.insert(n)).map_err(io_reason)?;
                reader.notify_read(got);
            }
            SummaryReadEvent::SeekRequest(to) => {
                let pos = file.seek(to).map_err(io_reason)?;
                reader.notify_seeked(pos);
            }
        }
    }
    Ok(reader.finish())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32_matches_the_ieee_check_value() {
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
    }
}
