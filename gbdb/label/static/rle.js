// COCO uncompressed run-length encoding of binary masks, as the server and the labels JSON use.
// Runs alternate 0 and 1 in column-major order, starting with a (possibly empty) run of 0.
// In the page a mask is a row-major Uint8Array of width * height, 1 inside.

export function decodeRle(rle, width, height) {
  const [h, w] = rle.size;
  if (h !== height || w !== width) {
    throw new Error(`mask of size ${w} x ${h} does not match the image's ${width} x ${height}`);
  }
  if (typeof rle.counts === "string") {
    throw new Error("compressed RLE is not expected from the server");
  }
  const out = new Uint8Array(width * height);
  let k = 0; // position in column-major order
  rle.counts.forEach((run, i) => {
    if (i % 2 === 1) {
      for (let t = k; t < k + run; t++) {
        const col = Math.floor(t / height);
        out[(t - col * height) * width + col] = 1;
      }
    }
    k += run;
  });
  return out;
}

export function encodeRle(mask, width, height) {
  const counts = [];
  let value = 0;
  let run = 0;
  for (let col = 0; col < width; col++) {
    for (let row = 0; row < height; row++) {
      const v = mask[row * width + col] ? 1 : 0;
      if (v !== value) {
        counts.push(run);
        value = v;
        run = 0;
      }
      run++;
    }
  }
  counts.push(run);
  return { size: [height, width], counts };
}

export function countOnes(mask) {
  let n = 0;
  for (let i = 0; i < mask.length; i++) n += mask[i];
  return n;
}
