//! `gather_rows` (rows picked by an index list on the device) against its CPU reference on fresh random lists:
//! a count below, at and past the capacity, indices past the source (zero rows), strided lists at an offset, row
//! widths 1 and 33, destinations poisoned before the run (`test_context`): the copy is exact. Bad shapes are
//! errors naming the op.

mod common;

use common::{test_context, Rng};
use tg_gpu::gpu::DType;
use tg_gpu::ops::gather_rows::{gather_rows, gather_rows_cpu, IndexList};

#[test]
fn gather_rows_matches_cpu() {
    let ctx = test_context();
    let mut rng = Rng::fresh("gather_rows");
    for (rows, width, cap, count) in [
        (7usize, 1usize, 5usize, 3u32),
        (2048, 33, 10, 10),
        (300, 33, 64, 90),
        (50, 4, 9, 0),
    ] {
        let at = IndexList {
            count_word: rng.below(5),
            first: 5 + rng.below(7),
            stride: 1 + rng.below(40),
        };
        let mut list: Vec<u32> = (0..at.first + cap * at.stride + 3)
            .map(|_| rng.below(1 << 30) as u32)
            .collect();
        list[at.count_word] = count;
        for k in 0..cap {
            // mostly valid indices, some past the source
            list[at.first + k * at.stride] = if rng.below(8) == 0 {
                (rows + rng.below(9)) as u32
            } else {
                rng.below(rows) as u32
            };
        }
        let src: Vec<u32> = (0..rows * width)
            .map(|_| rng.below(1 << 31) as u32 + 1)
            .collect();
        let want = gather_rows_cpu(&list, at, &src, width, cap);
        let l = ctx.upload(&list, &[list.len()], DType::U32).unwrap();
        let shape: Vec<usize> = if width == 1 {
            vec![rows]
        } else {
            vec![rows, width]
        };
        let s = ctx.upload(&src, &shape, DType::U32).unwrap();
        let dst = ctx
            .run("gather_rows test", |st| {
                let d = st.alloc(&[cap, width], DType::U32)?;
                gather_rows(st, &l, at, &s, &d)?;
                Ok(d)
            })
            .unwrap();
        let got = ctx.download_u32(&dst).unwrap();
        assert_eq!(
            got, want,
            "rows {rows} width {width} cap {cap} count {count} at {at:?}"
        );
        assert!(
            want[..width].iter().all(|&v| v != 0) || count == 0 || list[at.first] as usize >= rows
        );
    }
}

#[test]
fn gather_rows_refuses_bad_shapes() {
    let ctx = test_context();
    let l = ctx.upload(&[1u32, 0, 0], &[3], DType::U32).unwrap();
    let s = ctx.upload(&[0u32; 12], &[4, 3], DType::U32).unwrap();
    for (at, cap_words) in [
        (
            IndexList {
                count_word: 3,
                first: 1,
                stride: 1,
            },
            6,
        ),
        (
            IndexList {
                count_word: 0,
                first: 1,
                stride: 2,
            },
            6,
        ),
        (
            IndexList {
                count_word: 0,
                first: 1,
                stride: 1,
            },
            5,
        ),
    ] {
        let e = ctx
            .run("gather_rows bad", |st| {
                let d = st.alloc(&[cap_words], DType::U32)?;
                gather_rows(st, &l, at, &s, &d)
            })
            .unwrap_err()
            .to_string();
        assert!(e.contains("gather_rows"), "{e}");
    }
}
