//! The reading helper against what a hostile path can be: devices, FIFOs, directories,
//! sockets, symlinks out of a directory, oversized and lying files, bad text, bad PNGs.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::Path;

use step_io::{
    Kind, MAX_IMAGE_SIDE, Reason, decode_png, png_size, read_bytes, read_bytes_in, read_png,
    read_text, read_text_in,
};

fn png(width: u32, height: u32) -> Vec<u8> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, width, height);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header().unwrap();
        let data: Vec<u8> = (0..width * height * 3).map(|i| (i % 251) as u8).collect();
        w.write_image_data(&data).unwrap();
    }
    out
}

/// A PNG header claiming `width`×`height`, with a valid CRC, and nothing after it.
fn header_only(width: u32, height: u32) -> Vec<u8> {
    let mut v = vec![0x89, b'P', b'N', b'G', b'\r', b'\n', 0x1a, b'\n'];
    v.extend_from_slice(&13u32.to_be_bytes());
    v.extend_from_slice(b"IHDR");
    v.extend_from_slice(&width.to_be_bytes());
    v.extend_from_slice(&height.to_be_bytes());
    v.extend_from_slice(&[8, 2, 0, 0, 0]);
    v.extend_from_slice(&[0, 0, 0, 0]);
    v
}

fn reason(r: Result<impl std::fmt::Debug, step_io::ReadError>) -> Reason {
    r.unwrap_err().reason
}

#[test]
fn devices_and_their_symlinks_are_refused_without_reading() {
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("zero.png");
    std::os::unix::fs::symlink("/dev/zero", &link).unwrap();
    for path in [Path::new("/dev/zero"), link.as_path()] {
        for kind in Kind::ALL {
            let e = read_bytes(path, kind).unwrap_err();
            assert_eq!(
                e.reason,
                Reason::NotRegular {
                    what: "a character device"
                },
                "{e}"
            );
            assert!(
                e.to_string().starts_with(&path.display().to_string()),
                "{e}"
            );
        }
    }
}

#[test]
fn a_fifo_is_refused_at_once() {
    // Without the check this test would block forever in the open (nobody writes).
    let dir = tempfile::tempdir().unwrap();
    let fifo = dir.path().join("image.png");
    let ok = std::process::Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap();
    assert!(ok.success());
    let e = read_png(&fifo, None).unwrap_err();
    assert_eq!(
        e.reason,
        Reason::NotRegular {
            what: "a FIFO (named pipe)"
        }
    );
    assert!(e.to_string().contains("image.png"), "{e}");
}

#[test]
fn directories_and_sockets_are_not_files() {
    let dir = tempfile::tempdir().unwrap();
    assert_eq!(
        reason(read_text(dir.path(), Kind::Actions)),
        Reason::NotRegular {
            what: "a directory"
        }
    );
    let sock = dir.path().join("s.sock");
    let _listener = std::os::unix::net::UnixListener::bind(&sock).unwrap();
    assert_eq!(
        reason(read_text(&sock, Kind::State)),
        Reason::NotRegular { what: "a socket" }
    );
    assert_eq!(
        reason(read_text(&dir.path().join("none"), Kind::State)),
        Reason::Missing
    );
}

#[test]
fn each_kind_is_capped_at_its_size() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("s.json");
    let cap = Kind::State.cap() as usize;
    std::fs::write(&path, vec![b' '; cap]).unwrap();
    assert_eq!(read_bytes(&path, Kind::State).unwrap().len(), cap);
    std::fs::write(&path, vec![b' '; cap + 1]).unwrap();
    let e = read_bytes(&path, Kind::State).unwrap_err();
    assert_eq!(
        e.reason,
        Reason::TooLarge {
            kind: Kind::State,
            cap: cap as u64
        }
    );
    assert!(e.to_string().contains("64 KiB cap of a state file"), "{e}");
    // The same bytes are fine as a larger kind.
    assert!(read_bytes(&path, Kind::Actions).is_ok());
}

#[test]
fn text_drops_a_bom_and_names_the_line_of_bad_utf8() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("a.txt");
    std::fs::write(&path, b"\xef\xbb\xbfLeft: Idle | Right: Idle\n").unwrap();
    assert_eq!(
        read_text(&path, Kind::Actions).unwrap(),
        "Left: Idle | Right: Idle\n"
    );
    std::fs::write(&path, b"ok\nalso ok\nbad \xff here\n").unwrap();
    let e = read_text(&path, Kind::Actions).unwrap_err();
    assert_eq!(e.reason, Reason::NotUtf8 { line: 3, byte: 5 });
    assert!(e.to_string().contains("a.txt: line 3: not UTF-8"), "{e}");
}

#[test]
fn files_of_a_directory_stay_inside_it() {
    let root = tempfile::tempdir().unwrap();
    let ds = root.path().join("ds");
    std::fs::create_dir_all(ds.join("images")).unwrap();
    std::fs::write(ds.join("images/a.png"), png(4, 3)).unwrap();
    std::fs::write(root.path().join("secret.txt"), "x").unwrap();
    // A symlink inside, to a file inside: fine.
    std::os::unix::fs::symlink("a.png", ds.join("images/b.png")).unwrap();
    assert!(read_bytes_in(&ds, &ds.join("images/b.png"), Kind::Image).is_ok());
    assert_eq!(
        read_png(&ds.join("images/b.png"), Some(&ds)).unwrap().width,
        4
    );
    // Out by a symlink, or by `..`: refused, naming the path as given.
    std::os::unix::fs::symlink("../../secret.txt", ds.join("images/c.png")).unwrap();
    std::os::unix::fs::symlink("/dev/zero", ds.join("images/z.png")).unwrap();
    for rel in ["images/c.png", "images/z.png", "../secret.txt"] {
        let e = read_text_in(&ds, &ds.join(rel), Kind::Image).unwrap_err();
        assert!(matches!(e.reason, Reason::Outside { .. }), "{rel}: {e}");
        assert!(e.file.ends_with(rel), "{e}");
    }
    // The same escape named on the command line is followed (to a regular file).
    assert_eq!(
        read_text(&ds.join("images/c.png"), Kind::State).unwrap(),
        "x"
    );
}

#[test]
fn images_are_decoded_completely_and_their_size_capped() {
    let dir = tempfile::tempdir().unwrap();
    let good = png(8, 6);
    assert_eq!(decode_png(&good).unwrap(), (8, 6));
    let path = dir.path().join("i.png");
    std::fs::write(&path, &good).unwrap();
    let read = read_png(&path, None).unwrap();
    assert_eq!((read.width, read.height, read.bytes), (8, 6, good.clone()));

    // Every truncation fails, the header-only ones included.
    for cut in [
        0,
        7,
        20,
        33,
        good.len() / 2,
        good.len() - 12,
        good.len() - 1,
    ] {
        let e = decode_png(&good[..cut]).unwrap_err();
        assert!(matches!(e, Reason::BadImage { .. }), "cut {cut}: {e:?}");
    }
    // A flipped byte in the pixel data breaks its checksum.
    let mut bad = good.clone();
    let mid = good.len() - 20;
    bad[mid] ^= 0x55;
    assert!(decode_png(&bad).is_err());

    // Dimensions over the cap are refused from the header alone.
    for (w, h) in [(MAX_IMAGE_SIDE + 1, 1), (1, u32::MAX), (5000, 5000)] {
        assert_eq!(
            png_size(&header_only(w, h)),
            Err(Reason::ImageTooLarge {
                width: w,
                height: h
            })
        );
    }
    assert_eq!(png_size(&header_only(640, 480)), Ok((640, 480)));
    std::fs::write(&path, header_only(100_000, 100_000)).unwrap();
    let e = read_png(&path, None).unwrap_err();
    assert!(e.to_string().contains("100000×100000"), "{e}");
    std::fs::write(&path, b"GIF89a").unwrap();
    assert!(
        read_png(&path, None)
            .unwrap_err()
            .to_string()
            .contains("not a PNG")
    );
}
