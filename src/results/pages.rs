//! The Parquet layer of a run's files: parts encoded column-parallel, and
//! files of one schema concatenated without decoding, re-encoding or
//! recompressing anything, so merging 10^6 runs costs about a copy of their
//! bytes instead of a second encode: [`FileConcat`] appends whole files byte
//! for byte under one new footer (each part stays intact inside the result
//! and can be cut out again: a run stores its parts once, in runs.parquet and
//! alarms.parquet), and keeps other files as bytes no footer lists (the tally
//! parts).

use std::io::Write;
use std::ops::Range;

use anyhow::{Context as _, bail};
use polars::prelude::{ArrowDataType, CompatLevel, DataFrame, PlSmallStr, PolarsError, SchemaExt};
use polars_arrow::array::{Array, DictionaryArray, PrimitiveArray, Utf8ViewArray};
use polars_parquet::parquet::FallibleStreamingIterator;
use polars_parquet::parquet::page::{CompressedPage, Page};
use polars_parquet::parquet::write::compress;
use polars_parquet::parquet::write::{DynIter, DynStreamingIterator};
use polars_parquet::write::{
    CompressionOptions, Encoding, FileWriter, KeyValue, StatisticsOptions, Version, WriteOptions, array_to_columns,
    schema_to_metadata_key, to_parquet_schema,
};
use polars_parquet_format::FileMetaData as ThriftFileMetaData;
use polars_parquet_format::thrift::protocol::{TCompactInputProtocol, TCompactOutputProtocol};

/// The key of a part's label in its footer's key-value metadata: which
/// part of which chunk it is ([`part_bytes`], [`part_label`]), so a part
/// found where another should be is recognised. The files made of parts
/// leave it out of their own footer.
pub const PART_KEY: &str = "scara-mc.part";

/// A string column as the dictionary polars' Parquet writer makes of it
/// (distinct values in the order first met, keys into them, nulls left
/// out), found by comparing each value with the one before instead of
/// hashing every value twice (the writer's estimate of the distinct count,
/// then its dictionary). None for another column, or one with more than
/// min(len/4, 64) distinct values: the writer then decides as before.
/// Where it is Some, the writer would have made this dictionary too: it
/// writes plain pages instead only for more than 128 values of which it
/// estimates over 3/4 distinct, and its estimate of at most 65 distinct
/// values (64, and the nulls, which it hashes as "") stays far below 3/4
/// of 129.
fn string_dictionary(array: &dyn Array) -> Option<DictionaryArray<u32>> {
    let strings = array.as_any().downcast_ref::<Utf8ViewArray>()?;
    let most = (strings.len() / 4).min(64);
    let (mut distinct, mut keys) = (Vec::<&str>::new(), Vec::with_capacity(strings.len()));
    let mut last: Option<(&str, u32)> = None;
    for value in strings.iter() {
        let key = match (value, last) {
            (None, _) => 0,
            (Some(s), Some((l, k))) if l == s => k,
            (Some(s), _) => {
                let k = match distinct.iter().position(|&d| d == s) {
                    Some(i) => i as u32,
                    None if distinct.len() < most => {
                        distinct.push(s);
                        distinct.len() as u32 - 1
                    }
                    None => return None,
                };
                last = Some((s, k));
                k
            }
        };
        keys.push(key);
    }
    let keys = PrimitiveArray::new(ArrowDataType::UInt32, keys.into(), strings.validity().cloned());
    DictionaryArray::try_from_keys(keys, Utf8ViewArray::from_slice_values(&distinct).boxed(), false).ok()
}

/// How parts and the files made of them are written: as polars writes
/// Parquet (version 1 pages, min/max/null-count statistics), with LZ4;
/// [`part_bytes`] drops LZ4 and min/max per column where they do not pay.
fn write_options() -> WriteOptions {
    WriteOptions {
        statistics: StatisticsOptions::default(),
        version: Version::V1,
        compression: CompressionOptions::Lz4Raw,
        data_page_size: None,
    }
}

/// Appends whole Parquet files to one output, byte for byte, and ends it
/// with a footer listing all their row groups at the offsets where they now
/// lie. The appended files' own footers stay in the output as bytes no
/// reader visits (Parquet readers find every column chunk through the final
/// footer), so each appended file is a byte range of the output that is a
/// valid Parquet file on its own. The page indexes are left out of the final
/// footer: their page locations are offsets within each part (and with one
/// page per column chunk they serve no pruning).
pub struct FileConcat<W: Write> {
    dest: W,
    /// Bytes written so far.
    offset: u64,
    /// The first file's footer, gathering the row groups of all.
    footer: Option<ThriftFileMetaData>,
}

impl<W: Write> FileConcat<W> {
    pub fn new(dest: W) -> FileConcat<W> {
        FileConcat { dest, offset: 0, footer: None }
    }

    /// Appends the Parquet file `bytes` and returns where it now lies;
    /// every file must have the first one's schema.
    pub fn append(&mut self, bytes: &[u8]) -> anyhow::Result<Range<u64>> {
        let mut meta = thrift_footer(bytes)?;
        if self.footer.as_ref().is_some_and(|first| first.schema != meta.schema) {
            bail!("a part's columns differ from the first part's: they are not parts of one run");
        }
        let at = self.offset as i64;
        for group in &mut meta.row_groups {
            group.file_offset = group.file_offset.map(|o| o + at);
            group.ordinal = None;
            for column in &mut group.columns {
                column.file_offset += at;
                (column.column_index_offset, column.column_index_length) = (None, None);
                (column.offset_index_offset, column.offset_index_length) = (None, None);
                let chunk = column.meta_data.as_mut().context("a column chunk without its metadata")?;
                chunk.data_page_offset += at;
                for o in
                    [&mut chunk.dictionary_page_offset, &mut chunk.index_page_offset, &mut chunk.bloom_filter_offset]
                {
                    *o = o.map(|o| o + at);
                }
            }
        }
        self.dest.write_all(bytes)?;
        let range = self.offset..self.offset + bytes.len() as u64;
        self.offset = range.end;
        match &mut self.footer {
            None => self.footer = Some(meta),
            Some(first) => {
                first.num_rows += meta.num_rows;
                first.row_groups.append(&mut meta.row_groups);
            }
        }
        Ok(range)
    }

    /// Appends `bytes` (a whole Parquet file of any schema) as bytes no
    /// footer lists, and returns where they now lie: a part kept beside
    /// the listed ones, which only a reader that knows its range visits.
    pub fn append_unlisted(&mut self, bytes: &[u8]) -> anyhow::Result<Range<u64>> {
        self.dest.write_all(bytes)?;
        let range = self.offset..self.offset + bytes.len() as u64;
        self.offset = range.end;
        Ok(range)
    }

    /// Writes the footer and returns the destination; None if no file was appended.
    pub fn finish(mut self) -> anyhow::Result<Option<W>> {
        let Some(mut footer) = self.footer.take() else { return Ok(None) };
        // The first part's label is not the whole file's.
        if let Some(kv) = footer.key_value_metadata.as_mut() {
            kv.retain(|k| k.key != PART_KEY);
        }
        for (i, group) in footer.row_groups.iter_mut().enumerate() {
            group.ordinal = i16::try_from(i).ok();
        }
        let mut bytes = Vec::new();
        footer.write_to_out_protocol(&mut TCompactOutputProtocol::new(&mut bytes))?;
        let len = i32::try_from(bytes.len()).context("a Parquet footer over 2 GiB")?;
        bytes.extend_from_slice(&len.to_le_bytes());
        bytes.extend_from_slice(b"PAR1");
        self.dest.write_all(&bytes)?;
        self.dest.flush()?;
        Ok(Some(self.dest))
    }
}

/// The label a part was written with ([`PART_KEY`]); None where its footer
/// cannot be read or has none.
pub fn part_label(bytes: &[u8]) -> Option<String> {
    let kv = thrift_footer(bytes).ok()?.key_value_metadata?;
    kv.into_iter().find(|k| k.key == PART_KEY)?.value
}

/// The Thrift footer of the Parquet file `bytes`.
fn thrift_footer(bytes: &[u8]) -> anyhow::Result<ThriftFileMetaData> {
    let n = bytes.len();
    if n < 12 || &bytes[..4] != b"PAR1" || &bytes[n - 4..] != b"PAR1" {
        bail!("not a whole Parquet file ({n} bytes)");
    }
    let len = u32::from_le_bytes(bytes[n - 8..n - 4].try_into().expect("4 bytes")) as usize;
    if len > n - 12 {
        bail!("a Parquet footer longer than its file");
    }
    let footer = &bytes[n - 8 - len..n - 8];
    // The reader's budget counts what it allocates (8 bytes per list
    // entry, 2 per field), which a footer's own length bounds.
    let budget = 16 * len + 4096;
    ThriftFileMetaData::read_from_in_protocol(&mut TCompactInputProtocol::new(footer, budget))
        .context("reading a part's Parquet footer")
}

/// A part as Parquet (one row group per chunk of the frame), its columns
/// encoded and compressed in parallel on the current rayon pool: the
/// writing job runs beside the simulation, and its columns fill whichever
/// worker is free. Float columns are stored plain: polars would first
/// estimate each one's cardinality for a dictionary that outcomes, distinct
/// in nearly every row, never get. A column is LZ4-compressed where that
/// pays ([`lz4_pays`]: the constant and mostly-null columns, the
/// dictionaries; most outcome columns are as long compressed as not),
/// and gets min/max statistics where `min_max` says (readers skip row groups
/// by them, which pays for the columns clustered by instance, such as the
/// cell and swept values, and never for outcomes that vary run to run).
/// `label` is kept in the footer under [`PART_KEY`]. String columns are
/// handed to the writer as their dictionaries ([`string_dictionary`]).
pub fn part_bytes(
    df: &mut DataFrame,
    min_max: &(dyn Fn(&str) -> bool + Sync),
    label: Option<&str>,
) -> anyhow::Result<Vec<u8>> {
    encode_part(df, min_max, label, true)
}

/// [`part_bytes`], the string columns' dictionaries made by the writer
/// itself unless `strings_by_hand`.
fn encode_part(
    df: &mut DataFrame,
    min_max: &(dyn Fn(&str) -> bool + Sync),
    label: Option<&str>,
    strings_by_hand: bool,
) -> anyhow::Result<Vec<u8>> {
    use rayon::prelude::*;
    df.rechunk_mut();
    let schema = df.schema().to_arrow(CompatLevel::newest());
    // An empty part (a chunk that keeps no sampled row) is written plain:
    // polars cannot dictionary-encode an empty boolean column.
    let empty = df.height() == 0;
    let encodings: Vec<Vec<Encoding>> = schema
        .iter_values()
        .map(|f| {
            vec![if empty || f.dtype == ArrowDataType::Float64 { Encoding::Plain } else { Encoding::RleDictionary }]
        })
        .collect();
    let names: Vec<&PlSmallStr> = schema.iter_names().collect();
    let options = write_options();
    let fields = to_parquet_schema(&schema)?.fields().to_vec();
    let mut groups = Vec::new();
    for batch in df.iter_chunks(CompatLevel::newest(), false) {
        let rows = batch.height() as u64;
        let columns: Vec<Vec<CompressedPage>> = batch
            .columns()
            .par_iter()
            .zip(&fields)
            .zip(&encodings)
            .zip(&names)
            .map(|(((array, field), encoding), name)| -> anyhow::Result<Vec<CompressedPage>> {
                let mut options = options;
                if !min_max(name) {
                    (options.statistics.min_value, options.statistics.max_value) = (false, false);
                }
                let mut pages = Vec::new();
                let dictionary = match encoding[0] {
                    Encoding::RleDictionary if strings_by_hand => string_dictionary(array.as_ref()),
                    _ => None,
                };
                let array = dictionary.as_ref().map_or(array.as_ref(), |d| d as &dyn Array);
                for leaf in array_to_columns(array, field.clone(), options, encoding)? {
                    for page in leaf {
                        pages.push(page?);
                    }
                }
                // One codec per column chunk, as Parquet requires.
                let codec = match pages.iter().find_map(|p| if let Page::Data(d) = p { Some(d) } else { None }) {
                    Some(d) if !lz4_pays(d.buffer())? => CompressionOptions::Uncompressed,
                    _ => options.compression,
                };
                Ok(pages.into_iter().map(|p| compress(p, Vec::new(), codec)).collect::<Result<_, _>>()?)
            })
            .collect::<anyhow::Result<_>>()?;
        groups.push((rows, columns));
    }
    // The part's buffer sized once for its data pages, with room for the
    // dictionaries (small: they pay only where values repeat), the page
    // headers and indexes and the footer. Grown by doubling instead, it
    // copied itself over and again.
    let size = |p: &CompressedPage| match p {
        CompressedPage::Data(d) => d.compressed_size() + 64,
        CompressedPage::Dict(_) => 0,
    };
    let pages: usize = groups.iter().flat_map(|g| g.1.iter().flatten()).map(size).sum();
    let mut metadata = vec![schema_to_metadata_key(&schema)];
    metadata.extend(label.map(|l| KeyValue::new(PART_KEY.into(), l.to_string())));
    let mut writer = FileWriter::try_new(Vec::with_capacity(pages + (1 << 20)), schema, options)?;
    for (rows, columns) in groups {
        let group = columns
            .into_iter()
            .map(|pages| Ok(DynStreamingIterator::new(EncodedPages { pages: pages.into_iter(), page: None })));
        writer.write(rows, DynIter::new(group))?;
    }
    writer.end(Some(metadata))?;
    Ok(writer.into_inner())
}

/// Whether LZ4 shrinks a page by at least a third, judged on its first
/// 32 KiB. Below that it costs more time than it saves room: LZ4 runs at a
/// few hundred MB/s on outcome columns that it shrinks by a quarter.
fn lz4_pays(page: &[u8]) -> anyhow::Result<bool> {
    let sample = &page[..page.len().min(1 << 15)];
    if sample.len() < 4096 {
        return Ok(true);
    }
    let mut out = Vec::new();
    polars_parquet::parquet::compression::compress(CompressionOptions::Lz4Raw, sample, &mut out)?;
    Ok(out.len() * 3 < sample.len() * 2)
}

/// One column chunk's pages as encoded, for the writer.
struct EncodedPages {
    pages: std::vec::IntoIter<CompressedPage>,
    page: Option<CompressedPage>,
}

impl FallibleStreamingIterator for EncodedPages {
    type Item = CompressedPage;
    type Error = PolarsError;

    fn advance(&mut self) -> Result<(), PolarsError> {
        self.page = self.pages.next();
        Ok(())
    }

    fn get(&self) -> Option<&CompressedPage> {
        self.page.as_ref()
    }
}

#[cfg(test)]
mod tests {
    use polars::prelude::*;

    use super::FileConcat;

    fn parquet(df: &mut DataFrame) -> Vec<u8> {
        let mut buf = Vec::new();
        ParquetWriter::new(&mut buf).with_compression(ParquetCompression::Lz4Raw).finish(df).unwrap();
        buf
    }

    /// Parts with nulls, strings, flags and dictionary-friendly columns.
    fn part(first: u32, n: u32) -> DataFrame {
        let idx: Vec<u32> = (first..first + n).collect();
        let x: Vec<Option<f64>> = idx.iter().map(|&i| (i % 3 != 0).then(|| (i as f64).sqrt())).collect();
        let name: Vec<Option<&str>> =
            idx.iter().map(|&i| (i % 5 != 0).then_some(["a", "bb"][i as usize % 2])).collect();
        let flag: Vec<bool> = idx.iter().map(|&i| i % 7 == 0).collect();
        let cell: Vec<u32> = idx.iter().map(|&i| i / 1000).collect();
        df!("index" => idx, "x" => x, "name" => name, "flag" => flag, "cell" => cell).unwrap()
    }

    #[test]
    fn files_appended_whole_read_back_as_the_stacked_parts_and_stay_cut_out_able() {
        let parts = [part(0, 3000), part(3000, 1), part(3001, 2500)];
        let files: Vec<Vec<u8>> = parts.iter().map(|p| parquet(&mut p.clone())).collect();
        let mut c = FileConcat::new(Vec::new());
        let mut ranges = Vec::new();
        // Between the listed files, one of another schema that no footer lists.
        let unlisted = parquet(&mut df!("other" => [1u64, 2, 3]).unwrap());
        let mut beside = None;
        for (i, f) in files.iter().enumerate() {
            ranges.push(c.append(f).unwrap());
            if i == 0 {
                beside = Some(c.append_unlisted(&unlisted).unwrap());
            }
        }
        let bytes = c.finish().unwrap().expect("files were appended");
        let beside = beside.unwrap();
        assert_eq!(&bytes[beside.start as usize..beside.end as usize], unlisted.as_slice());
        let mut stacked = parts[0].clone();
        for p in &parts[1..] {
            stacked.vstack_mut(p).unwrap();
        }
        let all = ParquetReader::new(std::io::Cursor::new(bytes.clone())).finish().unwrap();
        assert!(all.equals_missing(&stacked), "{all}\n{stacked}");
        assert_eq!(all.schema(), stacked.schema());
        // Statistics survive the shift: a predicate that prunes row groups
        // by them finds the same rows as a scan of everything.
        let path = std::env::temp_dir().join(format!("scara-mc-concat-{}.parquet", std::process::id()));
        std::fs::write(&path, &bytes).unwrap();
        let late = LazyFrame::scan_parquet(path.to_str().unwrap().into(), Default::default())
            .unwrap()
            .filter(col("index").gt_eq(lit(3001u32)))
            .collect()
            .unwrap();
        std::fs::remove_file(&path).unwrap();
        assert!(late.equals_missing(&parts[2]), "{late}");
        for ((range, file), p) in ranges.iter().zip(&files).zip(&parts) {
            let slice = &bytes[range.start as usize..range.end as usize];
            assert_eq!(slice, file.as_slice(), "each file lies intact where append said");
            let back = ParquetReader::new(std::io::Cursor::new(slice)).finish().unwrap();
            assert!(back.equals_missing(p));
        }
        let mut other = FileConcat::new(Vec::new());
        other.append(&files[0]).unwrap();
        let err = other.append(&parquet(&mut part(10, 10).drop("x").unwrap())).unwrap_err().to_string();
        assert!(err.contains("differ"), "{err}");
        assert!(FileConcat::new(Vec::new()).append(&files[0][..100]).is_err(), "a cut file is refused");
    }

    #[test]
    fn a_part_compresses_only_what_shrinks_and_keeps_min_max_where_asked() {
        use polars_parquet::parquet::compression::Compression;
        use polars_parquet::parquet::read::read_metadata;
        // Bits a hash scrambles: LZ4 finds nothing to shrink in them.
        let noise: Vec<f64> = (0..20_000u64)
            .map(|i| (i.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 11) as f64 / (1u64 << 53) as f64)
            .collect();
        let mut df = df!(
            "noise" => noise,
            "constant" => vec![0.25f64; 20_000],
            "cell" => (0..20_000u32).map(|i| i / 7000).collect::<Vec<_>>()
        )
        .unwrap();
        let bytes = super::part_bytes(&mut df, &|name| name != "noise", Some("chunk 7")).unwrap();
        let meta = read_metadata(&mut std::io::Cursor::new(&bytes)).unwrap();
        let columns = meta.row_groups[0].parquet_columns();
        let (noise, constant) = (&columns[0], &columns[1]);
        assert_eq!(noise.compression(), Compression::Uncompressed);
        assert_eq!(constant.compression(), Compression::Lz4Raw);
        assert!(constant.compressed_size() * 20 < constant.uncompressed_size());
        let footer = super::thrift_footer(&bytes).unwrap();
        let stats: Vec<_> = footer.row_groups[0]
            .columns
            .iter()
            .map(|c| c.meta_data.as_ref().unwrap().statistics.clone().expect("null counts are kept"))
            .collect();
        assert_eq!((&stats[0].min_value, &stats[0].max_value), (&None, &None));
        assert_eq!(stats[1].min_value.as_deref(), Some(&0.25f64.to_le_bytes()[..]));
        assert_eq!(stats[1].max_value.as_deref(), Some(&0.25f64.to_le_bytes()[..]));
        assert_eq!(stats[2].max_value.as_deref(), Some(&2u32.to_le_bytes()[..]));
        assert!(stats.iter().all(|s| s.null_count == Some(0)));
        let back = ParquetReader::new(std::io::Cursor::new(&bytes)).finish().unwrap();
        assert!(back.equals_missing(&df));
        // The label stays with the part, and only with it: a file made of
        // labelled parts carries none of their labels in its own footer.
        assert_eq!(super::part_label(&bytes).as_deref(), Some("chunk 7"));
        let mut c = FileConcat::new(Vec::new());
        let first = c.append(&bytes).unwrap();
        c.append(&super::part_bytes(&mut df, &|_| true, Some("chunk 8")).unwrap()).unwrap();
        let merged = c.finish().unwrap().unwrap();
        assert_eq!(super::part_label(&merged), None);
        assert_eq!(super::part_label(&merged[first.start as usize..first.end as usize]).as_deref(), Some("chunk 7"));
        let whole = ParquetReader::new(std::io::Cursor::new(merged)).finish().unwrap();
        assert_eq!(whole.height(), 2 * df.height());
    }

    /// A string column handed to the writer as its dictionary gives the
    /// bytes the writer's own dictionary gives: values first met out of
    /// order, nulls among them, long values (kept outside the views), a
    /// column of nulls only, one value only; and a column of many distinct
    /// values is left to the writer.
    #[test]
    fn string_columns_as_dictionaries_give_the_writers_bytes() {
        let n = 5000usize;
        let words = ["zeta", "a rather long case name past twelve bytes", "alpha", "", "mid"];
        let runs: Vec<Option<&str>> = (0..n).map(|i| (i % 17 != 3).then_some(words[(i / 300) % 5])).collect();
        let scattered: Vec<Option<&str>> = (0..n).map(|i| (i % 11 != 0).then_some(words[(i * 7) % 5])).collect();
        let nulls: Vec<Option<&str>> = vec![None; n];
        let one = vec!["only"; n];
        let distinct: Vec<String> = (0..n).map(|i| format!("case {i}")).collect();
        let mut df = df!(
            "runs" => runs, "scattered" => scattered, "nulls" => nulls, "one" => one,
            "distinct" => distinct, "cell" => (0..n as u32).map(|i| i / 900).collect::<Vec<_>>()
        )
        .unwrap();
        for min_max in [true, false] {
            let by_hand = super::encode_part(&mut df, &|_| min_max, Some("p"), true).unwrap();
            let by_writer = super::encode_part(&mut df, &|_| min_max, Some("p"), false).unwrap();
            assert!(by_hand == by_writer, "min/max {min_max}: the bytes differ");
            let back = ParquetReader::new(std::io::Cursor::new(&by_hand)).finish().unwrap();
            assert!(back.equals_missing(&df));
        }
        let column =
            |name: &str| df.column(name).unwrap().as_materialized_series().rechunk().to_arrow(0, CompatLevel::newest());
        let dictionary = super::string_dictionary(column("runs").as_ref()).expect("few distinct values");
        assert_eq!(dictionary.values().len(), 5, "each value once, nulls not among them");
        assert!(super::string_dictionary(column("distinct").as_ref()).is_none());
        assert!(super::string_dictionary(column("cell").as_ref()).is_none(), "strings only");
    }
}
