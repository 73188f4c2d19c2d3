//! ParaView output: VTK XML unstructured grids (`.vtu`) and time-series collections (`.pvd`).
//!
//! Arrays are written inline as `format="binary"`: little-endian values
//! preceded by a UInt64 byte count, base64-encoded as one stream (the layout
//! VTK's own reader expects for uncompressed inline data). That is about half
//! the size of ASCII floats and loses no precision.

use std::io::{self, Write};
use std::path::Path;

use base64::engine::general_purpose::STANDARD;
use base64::write::EncoderWriter;

use super::atomic::write_atomic;

/// VTK cell type id of a single point.
const VTK_VERTEX: u8 = 1;
/// VTK cell type id of a two-point line.
const VTK_LINE: u8 = 3;

/// One recorded state of the particles.
///
/// All slices are indexed by particle and must have the same length.
pub struct ParticleFrame<'a> {
    /// Stable particle identifiers.
    pub ids: &'a [u64],
    /// Centre positions, m.
    pub positions: &'a [[f64; 3]],
    /// Radii, m.
    pub radii: &'a [f64],
    /// Translational velocities, m/s.
    pub velocities: &'a [[f64; 3]],
    /// Love–Weber particle stress, Pa, order xx, yy, zz, xy, yz, xz (compression positive).
    pub stress: &'a [[f64; 6]],
    /// Number of active contacts on each particle.
    pub contact_count: &'a [u32],
}

/// Contacts as line cells between the two particle centres (or centre and wall contact point): force chains.
///
/// All slices are indexed by contact and must have the same length.
pub struct ContactFrame<'a> {
    /// Line end points, m: first body centre, then second body centre or wall contact point.
    pub endpoints: &'a [([f64; 3], [f64; 3])],
    /// Normal force magnitude, N.
    pub normal_force: &'a [f64],
    /// Tangential force magnitude, N.
    pub tangential_force: &'a [f64],
    /// Total contact force on the first body, N.
    pub force: &'a [[f64; 3]],
    /// Whether the second body is a wall.
    pub is_wall: &'a [bool],
}

/// Writes `frame` as a `.vtu` file of VTK_VERTEX cells, one per particle.
///
/// Point data: `id` (UInt64), `radius` and `diameter` (m), `velocity` (m/s,
/// 3 components), `stress` (Pa, full symmetric 9-component tensor) and
/// `contact_count` (Int32). In ParaView, a Glyph filter with a sphere of
/// radius 0.5 scaled by `diameter` draws the particles at their true size.
/// Zero particles give a valid empty grid. Slices of unequal length are an
/// `InvalidInput` error and leave any existing file untouched.
pub fn write_particles_vtu(path: &Path, frame: &ParticleFrame) -> io::Result<()> {
    write_atomic(path, |w| {
        let n = frame.ids.len();
        check_len("positions", frame.positions.len(), "ids", n)?;
        check_len("radii", frame.radii.len(), "ids", n)?;
        check_len("velocities", frame.velocities.len(), "ids", n)?;
        check_len("stress", frame.stress.len(), "ids", n)?;
        check_len("contact_count", frame.contact_count.len(), "ids", n)?;

        begin_piece(w, n, n)?;
        writeln!(
            w,
            r#"<PointData Scalars="radius" Vectors="velocity" Tensors="stress">"#
        )?;
        data_array(w, "id", 1, frame.ids.iter().copied())?;
        data_array(w, "radius", 1, frame.radii.iter().copied())?;
        data_array(w, "diameter", 1, frame.radii.iter().map(|r| 2.0 * r))?;
        data_array(w, "velocity", 3, frame.velocities.iter().flatten().copied())?;
        // VTK tensors are full 3x3 row-major; expand the Voigt-like storage.
        let full = frame
            .stress
            .iter()
            .flat_map(|&[xx, yy, zz, xy, yz, xz]| [xx, xy, xz, xy, yy, yz, xz, yz, zz]);
        data_array(w, "stress", 9, full)?;
        // Int32 rather than UInt32: every VTK reader handles it; counts never exceed i32.
        let counts = frame
            .contact_count
            .iter()
            .map(|&c| i32::try_from(c).unwrap_or(i32::MAX));
        data_array(w, "contact_count", 1, counts)?;
        writeln!(w, "</PointData>")?;

        points(w, frame.positions.iter().flatten().copied())?;
        cells(w, n, 1, VTK_VERTEX)?;
        end_piece(w)
    })
}

/// Writes `frame` as a `.vtu` file of VTK_LINE cells, one per contact.
///
/// Cell data: `normal_force` and `tangential_force` (N), `force` (N, 3
/// components, on the first body) and `wall` (UInt8, 1 for wall contacts).
/// Each contact owns its two points, so the file has `2 * n` points. Zero
/// contacts give a valid empty grid. Slices of unequal length are an
/// `InvalidInput` error and leave any existing file untouched.
pub fn write_contacts_vtu(path: &Path, frame: &ContactFrame) -> io::Result<()> {
    write_atomic(path, |w| {
        let n = frame.endpoints.len();
        check_len("normal_force", frame.normal_force.len(), "endpoints", n)?;
        check_len(
            "tangential_force",
            frame.tangential_force.len(),
            "endpoints",
            n,
        )?;
        check_len("force", frame.force.len(), "endpoints", n)?;
        check_len("is_wall", frame.is_wall.len(), "endpoints", n)?;

        begin_piece(w, 2 * n, n)?;
        writeln!(w, r#"<CellData Scalars="normal_force" Vectors="force">"#)?;
        data_array(w, "normal_force", 1, frame.normal_force.iter().copied())?;
        data_array(
            w,
            "tangential_force",
            1,
            frame.tangential_force.iter().copied(),
        )?;
        data_array(w, "force", 3, frame.force.iter().flatten().copied())?;
        data_array(w, "wall", 1, frame.is_wall.iter().map(|&b| u8::from(b)))?;
        writeln!(w, "</CellData>")?;

        let pts = frame
            .endpoints
            .iter()
            .flat_map(|(a, b)| a.iter().chain(b.iter()).copied());
        points(w, pts)?;
        cells(w, n, 2, VTK_LINE)?;
        end_piece(w)
    })
}

/// A ParaView time series: `entries` are (time or stress value, file path relative to the .pvd).
///
/// ParaView shows the first value as "time"; it may be s or Pa, whatever
/// the caller uses to order the frames. Non-finite values are an
/// `InvalidInput` error, since VTK cannot parse them.
pub fn write_pvd(path: &Path, entries: &[(f64, String)]) -> io::Result<()> {
    write_atomic(path, |w| {
        if let Some((t, f)) = entries.iter().find(|(t, _)| !t.is_finite()) {
            return Err(invalid(format!("non-finite time {t} for {f}")));
        }
        writeln!(w, r#"<?xml version="1.0"?>"#)?;
        writeln!(
            w,
            r#"<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">"#
        )?;
        writeln!(w, "<Collection>")?;
        for (t, file) in entries {
            // `{:e}` keeps tiny/huge values short and round-trips exactly.
            writeln!(
                w,
                r#"<DataSet timestep="{t:e}" group="" part="0" file="{}"/>"#,
                xml_escape(file)
            )?;
        }
        writeln!(w, "</Collection>")?;
        writeln!(w, "</VTKFile>")
    })
}

fn invalid(msg: String) -> io::Error {
    io::Error::new(io::ErrorKind::InvalidInput, msg)
}

fn check_len(name: &str, len: usize, ref_name: &str, ref_len: usize) -> io::Result<()> {
    if len == ref_len {
        Ok(())
    } else {
        Err(invalid(format!(
            "{name} has {len} entries but {ref_name} has {ref_len}"
        )))
    }
}

fn xml_escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&apos;"),
            _ => out.push(c),
        }
    }
    out
}

/// A value type VTK can store, with its XML type name.
trait VtkScalar: Copy {
    const TYPE: &'static str;
    fn put_le(self, out: &mut Vec<u8>);
}

macro_rules! vtk_scalar {
    ($t:ty, $name:literal) => {
        impl VtkScalar for $t {
            const TYPE: &'static str = $name;
            fn put_le(self, out: &mut Vec<u8>) {
                out.extend_from_slice(&self.to_le_bytes());
            }
        }
    };
}
vtk_scalar!(f64, "Float64");
vtk_scalar!(u64, "UInt64");
vtk_scalar!(i64, "Int64");
vtk_scalar!(i32, "Int32");
vtk_scalar!(u8, "UInt8");

/// One inline binary `DataArray` with `ncomp` components per tuple.
fn data_array<T: VtkScalar>(
    w: &mut dyn Write,
    name: &str,
    ncomp: usize,
    values: impl IntoIterator<Item = T>,
) -> io::Result<()> {
    // Collect first: the byte-count header must precede the data in the base64 stream.
    let mut bytes = Vec::new();
    for v in values {
        v.put_le(&mut bytes);
    }
    write!(
        w,
        r#"<DataArray type="{}" Name="{name}" NumberOfComponents="{ncomp}" format="binary">"#,
        T::TYPE
    )?;
    {
        let mut enc = EncoderWriter::new(&mut *w, &STANDARD);
        enc.write_all(&(bytes.len() as u64).to_le_bytes())?;
        enc.write_all(&bytes)?;
        enc.finish()?;
    }
    writeln!(w, "</DataArray>")
}

fn begin_piece(w: &mut dyn Write, n_points: usize, n_cells: usize) -> io::Result<()> {
    writeln!(w, r#"<?xml version="1.0"?>"#)?;
    writeln!(
        w,
        r#"<VTKFile type="UnstructuredGrid" version="1.0" byte_order="LittleEndian" header_type="UInt64">"#
    )?;
    writeln!(w, "<UnstructuredGrid>")?;
    writeln!(
        w,
        r#"<Piece NumberOfPoints="{n_points}" NumberOfCells="{n_cells}">"#
    )
}

fn end_piece(w: &mut dyn Write) -> io::Result<()> {
    writeln!(w, "</Piece>")?;
    writeln!(w, "</UnstructuredGrid>")?;
    writeln!(w, "</VTKFile>")
}

fn points(w: &mut dyn Write, xyz: impl IntoIterator<Item = f64>) -> io::Result<()> {
    writeln!(w, "<Points>")?;
    data_array(w, "Points", 3, xyz)?;
    writeln!(w, "</Points>")
}

/// `n_cells` cells of one type, each using the next `per_cell` points in order.
fn cells(w: &mut dyn Write, n_cells: usize, per_cell: usize, cell_type: u8) -> io::Result<()> {
    let n_points = n_cells * per_cell;
    writeln!(w, "<Cells>")?;
    data_array(w, "connectivity", 1, (0..n_points).map(|i| i as i64))?;
    data_array(
        w,
        "offsets",
        1,
        (1..=n_cells).map(|c| (c * per_cell) as i64),
    )?;
    data_array(w, "types", 1, std::iter::repeat_n(cell_type, n_cells))?;
    writeln!(w, "</Cells>")
}

#[cfg(test)]
mod tests {
    use super::*;
    use base64::Engine;
    use quick_xml::Reader;
    use quick_xml::events::{BytesStart, Event};
    use std::collections::HashMap;

    /// A decoded `DataArray`: type name, component count, raw little-endian payload.
    struct Array {
        ty: String,
        ncomp: usize,
        data: Vec<u8>,
    }

    impl Array {
        fn f64s(&self) -> Vec<f64> {
            assert_eq!(self.ty, "Float64");
            self.data
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
                .collect()
        }
        fn i64s(&self) -> Vec<i64> {
            assert_eq!(self.ty, "Int64");
            self.data
                .chunks_exact(8)
                .map(|c| i64::from_le_bytes(c.try_into().expect("8 bytes")))
                .collect()
        }
        fn width(&self) -> usize {
            match self.ty.as_str() {
                "Float64" | "Int64" | "UInt64" => 8,
                "Int32" => 4,
                "UInt8" => 1,
                t => panic!("unexpected type {t}"),
            }
        }
        fn tuples(&self) -> usize {
            self.data.len() / (self.width() * self.ncomp)
        }
    }

    struct Vtu {
        n_points: usize,
        n_cells: usize,
        arrays: HashMap<String, Array>,
    }

    fn attr(e: &BytesStart, key: &str) -> Option<String> {
        e.attributes()
            .map(|a| a.expect("attribute"))
            .find(|a| a.key.as_ref() == key)
            .map(|a| a.value.into_owned())
    }

    /// Parses a .vtu with a real XML parser (which checks tag nesting) and decodes every array.
    fn parse_vtu(path: &Path) -> Vtu {
        let text = std::fs::read_to_string(path).expect("read vtu");
        let mut r = Reader::from_str(&text);
        let mut out = Vtu {
            n_points: usize::MAX,
            n_cells: usize::MAX,
            arrays: HashMap::new(),
        };
        let mut current: Option<(String, String, usize)> = None;
        loop {
            match r.read_event().expect("well-formed XML") {
                Event::Start(e) if e.name().as_ref() == "Piece" => {
                    out.n_points = attr(&e, "NumberOfPoints")
                        .expect("np")
                        .parse()
                        .expect("int");
                    out.n_cells = attr(&e, "NumberOfCells").expect("nc").parse().expect("int");
                }
                Event::Start(e) if e.name().as_ref() == "DataArray" => {
                    assert_eq!(attr(&e, "format").as_deref(), Some("binary"));
                    current = Some((
                        attr(&e, "Name").expect("Name"),
                        attr(&e, "type").expect("type"),
                        attr(&e, "NumberOfComponents").map_or(1, |s| s.parse().expect("int")),
                    ));
                }
                Event::Text(t) => {
                    if let Some((name, ty, ncomp)) = current.take() {
                        let raw = STANDARD.decode(t.as_ref()).expect("base64");
                        let (head, data) = raw.split_at(8);
                        let len = u64::from_le_bytes(head.try_into().expect("header"));
                        assert_eq!(len as usize, data.len(), "byte-count header of {name}");
                        let a = Array {
                            ty,
                            ncomp,
                            data: data.to_vec(),
                        };
                        out.arrays.insert(name, a);
                    }
                }
                Event::Eof => break,
                _ => {}
            }
        }
        out
    }

    #[test]
    fn particles_round_trip() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("particles.vtu");
        let frame = ParticleFrame {
            ids: &[10, 11, 12],
            positions: &[[0.0, 0.0, 0.0], [1e-3, 2e-3, 3e-3], [-1.5, 0.25, 7.0]],
            radii: &[0.5e-3, 1e-3, 2e-3],
            velocities: &[[0.0, 0.0, -1.0], [0.1, 0.2, 0.3], [0.0; 3]],
            stress: &[
                [1.0, 2.0, 3.0, 4.0, 5.0, 6.0],
                [0.0; 6],
                [1e5, 2e5, 3e5, -1e3, 0.0, 7.5],
            ],
            contact_count: &[0, 3, 6],
        };
        write_particles_vtu(&p, &frame).expect("write");
        let v = parse_vtu(&p);
        assert_eq!((v.n_points, v.n_cells), (3, 3));
        for (name, ncomp) in [
            ("id", 1),
            ("radius", 1),
            ("diameter", 1),
            ("velocity", 3),
            ("stress", 9),
            ("contact_count", 1),
            ("Points", 3),
            ("connectivity", 1),
            ("offsets", 1),
            ("types", 1),
        ] {
            let a = &v.arrays[name];
            assert_eq!(a.ncomp, ncomp, "{name}");
            assert_eq!(a.tuples(), 3, "{name}");
        }
        assert_eq!(v.arrays["id"].ty, "UInt64");
        assert_eq!(v.arrays["contact_count"].ty, "Int32");
        assert_eq!(v.arrays["diameter"].f64s(), vec![1e-3, 2e-3, 4e-3]);
        assert_eq!(v.arrays["Points"].f64s()[3..6], [1e-3, 2e-3, 3e-3]);
        let s = v.arrays["stress"].f64s();
        assert_eq!(s[..9], [1.0, 4.0, 6.0, 4.0, 2.0, 5.0, 6.0, 5.0, 3.0]);
        assert_eq!(v.arrays["offsets"].i64s(), vec![1, 2, 3]);
        assert_eq!(v.arrays["types"].data, vec![VTK_VERTEX; 3]);
    }

    #[test]
    fn contacts_round_trip() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("contacts.vtu");
        let frame = ContactFrame {
            endpoints: &[
                ([0.0, 0.0, 0.0], [1.0, 0.0, 0.0]),
                ([1.0, 0.0, 0.0], [1.0, 0.0, -0.5]),
            ],
            normal_force: &[10.0, 2.5],
            tangential_force: &[1.0, 0.0],
            force: &[[-10.0, 1.0, 0.0], [0.0, 0.0, 2.5]],
            is_wall: &[false, true],
        };
        write_contacts_vtu(&p, &frame).expect("write");
        let v = parse_vtu(&p);
        assert_eq!((v.n_points, v.n_cells), (4, 2));
        assert_eq!(v.arrays["Points"].tuples(), 4);
        assert_eq!(v.arrays["normal_force"].f64s(), vec![10.0, 2.5]);
        assert_eq!(v.arrays["force"].tuples(), 2);
        assert_eq!(v.arrays["wall"].data, vec![0, 1]);
        assert_eq!(v.arrays["connectivity"].i64s(), vec![0, 1, 2, 3]);
        assert_eq!(v.arrays["offsets"].i64s(), vec![2, 4]);
        assert_eq!(v.arrays["types"].data, vec![VTK_LINE; 2]);
        assert_eq!(v.arrays["Points"].f64s()[9..], [1.0, 0.0, -0.5]);
    }

    #[test]
    fn empty_frames_are_valid() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("p.vtu");
        let pf = ParticleFrame {
            ids: &[],
            positions: &[],
            radii: &[],
            velocities: &[],
            stress: &[],
            contact_count: &[],
        };
        write_particles_vtu(&p, &pf).expect("write");
        let v = parse_vtu(&p);
        assert_eq!((v.n_points, v.n_cells), (0, 0));
        assert!(v.arrays.values().all(|a| a.data.is_empty()));
        assert_eq!(v.arrays.len(), 10);

        let c = dir.path().join("c.vtu");
        let cf = ContactFrame {
            endpoints: &[],
            normal_force: &[],
            tangential_force: &[],
            force: &[],
            is_wall: &[],
        };
        write_contacts_vtu(&c, &cf).expect("write");
        let v = parse_vtu(&c);
        assert_eq!((v.n_points, v.n_cells), (0, 0));
        assert_eq!(v.arrays.len(), 8);
    }

    #[test]
    fn length_mismatch_is_an_error_and_writes_nothing() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("bad.vtu");
        let pf = ParticleFrame {
            ids: &[1, 2],
            positions: &[[0.0; 3]; 2],
            radii: &[1.0],
            velocities: &[[0.0; 3]; 2],
            stress: &[[0.0; 6]; 2],
            contact_count: &[0, 0],
        };
        let err = write_particles_vtu(&p, &pf).expect_err("mismatch");
        assert_eq!(err.kind(), io::ErrorKind::InvalidInput);
        assert!(err.to_string().contains("bad.vtu") && err.to_string().contains("radii"));
        assert!(!p.exists());
        assert_eq!(std::fs::read_dir(dir.path()).expect("dir").count(), 0);
    }

    #[test]
    fn pvd_lists_datasets() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("series.pvd");
        let entries = vec![
            (0.0, "frames/p_0000.vtu".to_string()),
            (1.25e5, "frames/p_0001.vtu".to_string()),
            (3e-7, "a&b.vtu".to_string()),
        ];
        write_pvd(&p, &entries).expect("write");
        let text = std::fs::read_to_string(&p).expect("read");
        let mut r = Reader::from_str(&text);
        let mut got = Vec::new();
        loop {
            match r.read_event().expect("well-formed XML") {
                Event::Empty(e) if e.name().as_ref() == "DataSet" => {
                    let t: f64 = attr(&e, "timestep").expect("t").parse().expect("float");
                    got.push((t, attr(&e, "file").expect("file")));
                }
                Event::Eof => break,
                _ => {}
            }
        }
        assert_eq!(got.len(), 3);
        assert_eq!(got[1], (1.25e5, "frames/p_0001.vtu".to_string()));
        assert_eq!(got[2], (3e-7, "a&amp;b.vtu".to_string()));
        assert!(text.contains(r#"type="Collection""#));

        let err = write_pvd(&p, &[(f64::NAN, "x.vtu".into())]).expect_err("nan");
        assert_eq!(err.kind(), io::ErrorKind::InvalidInput);
        // The earlier, valid file survives a failed rewrite.
        assert!(
            std::fs::read_to_string(&p)
                .expect("read")
                .contains("p_0001")
        );
    }
}
