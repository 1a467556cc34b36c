//! Typed access to iceoryx2's record files (`iceoryx2-userland-record-and-replay`,
//! the format `iox2 service record` writes and `iox2 service replay` reads):
//! one file per service, a header naming the service and its types, then one
//! record per message (timestamp in ms, iceoryx2's system header, the payload
//! bytes exactly as they crossed shared memory).

use super::direct::DirectAppend;
use super::RecordError;
use iceoryx2::prelude::{SemanticString, ServiceName};
use iceoryx2::service::header::publish_subscribe::Header;
use iceoryx2::service::static_config::message_type_details::{TypeDetail, TypeVariant};
use iceoryx2_userland_record_and_replay::prelude::*;
use iceoryx2_userland_record_and_replay::record_header::RecordHeader;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// The representation every selftrig record file uses: iceoryx2's raw dump
/// (`--data-representation iox2-dump` in the `iox2` tools); the human
/// readable one writes three characters per payload byte.
pub const REPRESENTATION: DataRepresentation = DataRepresentation::Iox2Dump;

/// Plain data, as the nodes' loans use it ([`crate::messages::Plain`]):
/// its bytes are the message.
pub use crate::messages::Plain;

// SAFETY: `#[repr(C)]`, only u32/u64/f64 fields and arrays of them, padding explicit.
unsafe impl Plain for super::PlantEvent {}

/// The bytes of a plain value.
pub fn bytes_of<T: Plain>(v: &T) -> &[u8] {
    // SAFETY: T is Plain: size_of::<T>() initialised bytes.
    unsafe { std::slice::from_raw_parts((v as *const T).cast::<u8>(), std::mem::size_of::<T>()) }
}

/// The bytes of iceoryx2's system header of a received sample.
pub fn header_bytes(h: &Header) -> &[u8] {
    // SAFETY: Header is `#[repr(C)]` plain data (ids and counters), read only;
    // the iox2 recorder takes the same bytes.
    unsafe { std::slice::from_raw_parts((h as *const Header).cast::<u8>(), std::mem::size_of::<Header>()) }
}

fn file_path(path: &Path) -> Result<FilePath, RecordError> {
    FilePath::new(path.as_os_str().as_encoded_bytes()).map_err(|e| RecordError::Format {
        path: path.to_path_buf(),
        what: format!("not a valid iceoryx2 file path ({e:?})"),
    })
}

/// One record file being written.
///
/// The crate's `Recorder` writes the file's header; the records are then
/// appended here, in the layout its `Recorder::write` uses for
/// [`DataRepresentation::Iox2Dump`] (little-endian u64 timestamp in ms, then
/// system header, user header and payload, each after its u64 length),
/// in large blocks around the page cache ([`DirectAppend`]): the crate's
/// own writer issues seven write(2) calls and one `format!` per record and
/// takes no `Write` of ours. Its
/// `Replayer` reads these files back (`read_all`, tests/replay.rs).
pub struct RecordWriter {
    file: DirectAppend,
    path: PathBuf,
    system_header: usize,
    payload: usize,
    last_ms: u64,
    /// Records written.
    pub records: u64,
    /// Payload bytes written.
    pub payload_bytes: u64,
}

impl RecordWriter {
    /// Create `path` for `service` whose messages have `types` (fixed-size
    /// payload, no user header), written in blocks of `block` bytes
    /// ([`DirectAppend::open`]).
    pub fn create(path: &Path, service: &str, types: &ServiceTypes, block: usize) -> Result<Self, RecordError> {
        let name = ServiceName::new(service).map_err(|e| RecordError::Format {
            path: path.to_path_buf(),
            what: format!("service name {service:?} ({e:?})"),
        })?;
        let write_error = |what: String| RecordError::Write {
            path: path.to_path_buf(),
            what,
        };
        if types.user_header.size() != 0 {
            return Err(write_error("a user header: selftrig's services have none".into()));
        }
        // The header, by the crate itself; dropping its recorder closes the file.
        drop(
            RecorderBuilder::new(types)
                .data_representation(REPRESENTATION)
                .messaging_pattern(iceoryx2::prelude::MessagingPattern::PublishSubscribe)
                .create(&file_path(path)?, &name)
                .map_err(|e| write_error(e.to_string()))?,
        );
        let file = DirectAppend::open(path, block).map_err(|e| write_error(e.to_string()))?;
        Ok(Self {
            file,
            path: path.to_path_buf(),
            system_header: types.system_header.size(),
            payload: types.payload.size(),
            last_ms: 0,
            records: 0,
            payload_bytes: 0,
        })
    }

    /// Append one message seen `at` after the recording started (never
    /// earlier than the previous one: the format's timeline is monotonic).
    /// Copies into the buffer; allocates nothing.
    pub fn write(&mut self, at: Duration, system_header: &[u8], payload: &[u8]) -> Result<(), RecordError> {
        if system_header.len() != self.system_header || payload.len() != self.payload {
            return Err(RecordError::Write {
                path: self.path.clone(),
                what: format!(
                    "a record of {} + {} bytes in a file of {} + {}",
                    system_header.len(),
                    payload.len(),
                    self.system_header,
                    self.payload
                ),
            });
        }
        self.last_ms = self.last_ms.max(at.as_millis() as u64);
        let len = |b: &[u8]| (b.len() as u64).to_le_bytes();
        let parts: [&[u8]; 6] = [
            &self.last_ms.to_le_bytes(),
            &len(system_header),
            system_header,
            &0u64.to_le_bytes(),
            &len(payload),
            payload,
        ];
        for part in parts {
            self.file.write_all(part).map_err(|e| RecordError::Write {
                path: self.path.clone(),
                what: e.to_string(),
            })?;
        }
        self.records += 1;
        self.payload_bytes += payload.len() as u64;
        Ok(())
    }

    /// Write out what is buffered and close the file.
    pub fn finish(self) -> Result<(), RecordError> {
        self.file.finish().map_err(|e| RecordError::Write {
            path: self.path.clone(),
            what: e.to_string(),
        })
    }
}

/// The types of a file of `T` written without a live service (the plant's
/// own log): fixed-size payload, no user header, iceoryx2's system header.
pub fn types_of<T: Plain + iceoryx2::prelude::ZeroCopySend>() -> ServiceTypes {
    ServiceTypes {
        payload: TypeDetail::new::<T>(TypeVariant::FixedSize),
        user_header: TypeDetail::new::<()>(TypeVariant::FixedSize),
        system_header: TypeDetail::new::<Header>(TypeVariant::FixedSize),
    }
}

/// Every record of `path` as `T`, with its timestamp, read by iceoryx2's
/// own replayer; the file's payload type must have `T`'s size.
pub fn read_all<T: Plain>(path: &Path) -> Result<(RecordHeader, Vec<(Duration, T)>), RecordError> {
    let format = |what: String| RecordError::Format {
        path: path.to_path_buf(),
        what,
    };
    // The dump header is the raw RecordHeader: check that the file starts
    // as one of this iceoryx2 version before the replayer takes it (an
    // arbitrary file is refused here, not misread).
    let bytes = std::fs::read(path).map_err(|e| RecordError::Read {
        path: path.to_path_buf(),
        source: e,
    })?;
    let version = iceoryx2_bb_elementary::package_version::PackageVersion::get();
    let want: Vec<u8> = [version.major(), version.minor(), version.patch()]
        .iter()
        .flat_map(|v| v.to_ne_bytes())
        .collect();
    if bytes.len() < std::mem::size_of::<RecordHeader>() || bytes[..want.len()] != want[..] {
        return Err(format("not an iceoryx2 record file of this iceoryx2 version".into()));
    }
    let replayer = ReplayerOpener::new(&file_path(path)?)
        .data_representation(REPRESENTATION)
        .open()
        .map_err(|e| format(e.to_string()))?;
    let header = replayer.header().clone();
    let size = header.details.types.payload.size();
    if size != std::mem::size_of::<T>() {
        return Err(format(format!(
            "payload of {size} bytes, expected {} ({})",
            std::mem::size_of::<T>(),
            std::any::type_name::<T>()
        )));
    }
    let records = replayer.read_into_buffer().map_err(|e| format(e.to_string()))?;
    let rows = records
        .into_iter()
        .map(|r| {
            let mut v = T::default();
            // SAFETY: T is Plain and the replayer checked the payload has T's size.
            unsafe {
                std::ptr::copy_nonoverlapping(r.payload.as_ptr(), (&mut v as *mut T).cast::<u8>(), size);
            }
            (r.timestamp, v)
        })
        .collect();
    Ok((header, rows))
}
