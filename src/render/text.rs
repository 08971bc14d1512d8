//! Captions on images: a 5x7 bitmap font (upper-case letters, digits and the punctuation that
//! figures need), drawn at an integer scale. Lower-case letters are drawn as upper-case; any
//! other character is a blank.

use super::Image;

/// Glyph rows, top to bottom, `#` for an inked pixel.
const GLYPHS: &[(char, &str)] = &[
    ('A', ".###. #...# #...# ##### #...# #...# #...#"),
    ('B', "####. #...# #...# ####. #...# #...# ####."),
    ('C', ".###. #...# #.... #.... #.... #...# .###."),
    ('D', "####. #...# #...# #...# #...# #...# ####."),
    ('E', "##### #.... #.... ####. #.... #.... #####"),
    ('F', "##### #.... #.... ####. #.... #.... #...."),
    ('G', ".###. #...# #.... #.### #...# #...# .####"),
    ('H', "#...# #...# #...# ##### #...# #...# #...#"),
    ('I', ".###. ..#.. ..#.. ..#.. ..#.. ..#.. .###."),
    ('J', "..### ...#. ...#. ...#. ...#. #..#. .##.."),
    ('K', "#...# #..#. #.#.. ##... #.#.. #..#. #...#"),
    ('L', "#.... #.... #.... #.... #.... #.... #####"),
    ('M', "#...# ##.## #.#.# #.#.# #...# #...# #...#"),
    ('N', "#...# #...# ##..# #.#.# #..## #...# #...#"),
    ('O', ".###. #...# #...# #...# #...# #...# .###."),
    ('P', "####. #...# #...# ####. #.... #.... #...."),
    ('Q', ".###. #...# #...# #...# #.#.# #..#. .##.#"),
    ('R', "####. #...# #...# ####. #.#.. #..#. #...#"),
    ('S', ".#### #.... #.... .###. ....# ....# ####."),
    ('T', "##### ..#.. ..#.. ..#.. ..#.. ..#.. ..#.."),
    ('U', "#...# #...# #...# #...# #...# #...# .###."),
    ('V', "#...# #...# #...# #...# #...# .#.#. ..#.."),
    ('W', "#...# #...# #...# #.#.# #.#.# #.#.# .#.#."),
    ('X', "#...# #...# .#.#. ..#.. .#.#. #...# #...#"),
    ('Y', "#...# #...# .#.#. ..#.. ..#.. ..#.. ..#.."),
    ('Z', "##### ....# ...#. ..#.. .#... #.... #####"),
    ('0', ".###. #...# #..## #.#.# ##..# #...# .###."),
    ('1', "..#.. .##.. ..#.. ..#.. ..#.. ..#.. .###."),
    ('2', ".###. #...# ....# ...#. ..#.. .#... #####"),
    ('3', "##### ...#. ..#.. ...#. ....# #...# .###."),
    ('4', "...#. ..##. .#.#. #..#. ##### ...#. ...#."),
    ('5', "##### #.... ####. ....# ....# #...# .###."),
    ('6', "..##. .#... #.... ####. #...# #...# .###."),
    ('7', "##### ....# ...#. ..#.. .#... .#... .#..."),
    ('8', ".###. #...# #...# .###. #...# #...# .###."),
    ('9', ".###. #...# #...# .#### ....# ...#. .##.."),
    ('.', "..... ..... ..... ..... ..... .##.. .##.."),
    (',', "..... ..... ..... ..... .##.. ..#.. .#..."),
    (':', "..... .##.. .##.. ..... .##.. .##.. ....."),
    ('/', "..... ....# ...#. ..#.. .#... #.... ....."),
    ('-', "..... ..... ..... ##### ..... ..... ....."),
    ('+', "..... ..#.. ..#.. ##### ..#.. ..#.. ....."),
    ('=', "..... ..... ##### ..... ##### ..... ....."),
    ('%', "##... ##..# ...#. ..#.. .#... #..## ...##"),
    ('(', "...#. ..#.. .#... .#... .#... ..#.. ...#."),
    (')', ".#... ..#.. ...#. ...#. ...#. ..#.. .#..."),
    ('_', "..... ..... ..... ..... ..... ..... #####"),
];

/// Width of one character cell at scale 1 (5 pixels and a gap).
pub const CHAR_WIDTH: u32 = 6;
/// Height of one line at scale 1 (7 pixels and a gap).
pub const LINE_HEIGHT: u32 = 9;

fn glyph(c: char) -> Option<&'static str> {
    let c = c.to_ascii_uppercase();
    GLYPHS.iter().find(|(g, _)| *g == c).map(|(_, rows)| *rows)
}

/// Draws `text` with its top-left corner at `(x, y)`, each font pixel `scale` pixels square,
/// clipped to the image.
pub fn draw_text(image: &mut Image, x: u32, y: u32, scale: u32, color: [u8; 3], text: &str) {
    let scale = scale.max(1);
    for (n, c) in text.chars().enumerate() {
        let Some(rows) = glyph(c) else { continue };
        let left = x + n as u32 * CHAR_WIDTH * scale;
        for (row, bits) in rows.split(' ').enumerate() {
            for (col, bit) in bits.bytes().enumerate() {
                if bit != b'#' {
                    continue;
                }
                for dy in 0..scale {
                    for dx in 0..scale {
                        let px = left + col as u32 * scale + dx;
                        let py = y + row as u32 * scale + dy;
                        if px < image.width && py < image.height {
                            let i = 3 * (py * image.width + px) as usize;
                            image.pixels[i..i + 3].copy_from_slice(&color);
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_glyph_is_seven_rows_of_five() {
        for (c, rows) in GLYPHS {
            let rows: Vec<&str> = rows.split(' ').collect();
            assert_eq!(rows.len(), 7, "{c}");
            assert!(rows.iter().all(|r| r.len() == 5), "{c}");
        }
    }

    #[test]
    fn text_inks_the_pixels_of_its_glyphs_and_nothing_else() {
        let mut image = Image::filled(40, 20, [255, 255, 255]);
        draw_text(&mut image, 1, 2, 2, [0, 0, 0], "-");
        let inked: Vec<(u32, u32)> = (0..20)
            .flat_map(|y| (0..40).map(move |x| (x, y)))
            .filter(|&(x, y)| image.pixels[3 * (y * 40 + x) as usize] == 0)
            .collect();
        // The dash is row 3, columns 0..5, doubled: x 1..11, y 8..10.
        assert_eq!(inked.len(), 5 * 2 * 2);
        assert!(
            inked
                .iter()
                .all(|&(x, y)| (1..11).contains(&x) && (8..10).contains(&y))
        );
        let mut clipped = Image::filled(4, 4, [255, 255, 255]);
        draw_text(&mut clipped, 2, 2, 3, [0, 0, 0], "W w?");
        assert!(clipped.pixels.contains(&0));
    }
}
