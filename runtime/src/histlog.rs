//! Latency histograms on disk in HdrHistogram's standard interval-log format
//! (readable by HdrHistogram's own HistogramLogProcessor and by the
//! hdrhistogram crate's `IntervalLogIterator`): one tagged interval per
//! histogram, V2 deflate-compressed.

use crate::latency::LatencyHist;
use hdrhistogram::serialization::interval_log::{IntervalLogWriterBuilder, Tag};
use hdrhistogram::serialization::V2DeflateSerializer;
use std::io::{self, Write};
use std::path::Path;
use std::time::{Duration, SystemTime};

/// The first line of every log, as HdrHistogram's Java writer emits it.
pub const FORMAT_HEADER: &str = "#[Histogram log format version 1.3]";
const LEGEND: &str = "\"StartTimestamp\",\"Interval_Length\",\"Interval_Max\",\"Interval_Compressed_Histogram\"";

/// Write `hists` (values in ns) to `path`, atomically.
pub fn write(path: &Path, hists: &[&LatencyHist]) -> io::Result<()> {
    let mut buf = Vec::new();
    writeln!(buf, "{FORMAT_HEADER}")?;
    let mut serializer = V2DeflateSerializer::new();
    {
        let mut w = IntervalLogWriterBuilder::new()
            .add_comment("selftrig latency histograms, values in nanoseconds; one interval per tag")
            .with_start_time(SystemTime::now())
            .with_base_time(SystemTime::now())
            .begin_log_with(&mut buf, &mut serializer)?;
        w.write_comment(LEGEND.trim_matches('#'))?;
        for h in hists {
            let tag = Tag::new(h.name).ok_or_else(|| io::Error::other(format!("bad tag {}", h.name)))?;
            w.write_histogram(h.histogram(), Duration::ZERO, Duration::from_secs(1), Some(tag))
                .map_err(|e| io::Error::other(format!("{e:?}")))?;
        }
    }
    crate::record::write_atomic(path, &buf)
}
