/* The compiled reference of the benchmark: one plain Gauss-Seidel sweep over the free rows of a
 * symmetric CSR matrix A (float64 data, int32 indices), in the given row order, on an (n, d)
 * row-major coordinate array: x_i <- -(sum_{j != i} a_ij x_j) / a_ii. Single thread. */
#include <stdint.h>

void gs_sweep(int64_t n_rows, const int32_t *rows, const int64_t *indptr, const int32_t *indices,
              const double *data, int64_t d, double *x)
{
    for (int64_t r = 0; r < n_rows; ++r) {
        int32_t i = rows[r];
        double acc[3] = {0.0, 0.0, 0.0};
        double diag = 0.0;
        for (int64_t k = indptr[i]; k < indptr[i + 1]; ++k) {
            int32_t j = indices[k];
            double a = data[k];
            if (j == i) { diag = a; continue; }
            for (int64_t c = 0; c < d; ++c) acc[c] += a * x[(int64_t)j * d + c];
        }
        for (int64_t c = 0; c < d; ++c) x[(int64_t)i * d + c] = -acc[c] / diag;
    }
}
