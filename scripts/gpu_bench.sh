#!/usr/bin/env bash
# Runs the pipeline benchmark (benches/pipeline.rs) on a machine with a GPU: it builds nothing and
# needs no network there. It prints the adapter, then in one run the CPU path, the GPU path and
# batches of 1, 4 and 16 frames, with the GPU path's submissions and bytes moved per frame.
#
# Prepare on the build machine (see docs/gpu.md):
#   cargo bench --bench pipeline --no-run            # prints "Executable ... (target/release/deps/pipeline-HASH)"
#   mkdir -p gpu-debs && (cd gpu-debs && apt-get download libvulkan1)   # the Vulkan loader
#   # optional, a software adapter for a dry run: apt-get download mesa-vulkan-drivers (needs its libLLVM)
# Carry the executable, this script and gpu-debs/ to the GPU machine, then:
#   scripts/gpu_bench.sh path/to/pipeline-HASH [gpu-debs] [criterion arguments, e.g. a filter]
#
# The .deb files are unpacked into a private folder (never into /) and put on LD_LIBRARY_PATH; the
# GPU's own driver (its ICD file) is taken from the machine. CITRUS_BENCH_QUICK=1 (the default here;
# set it to 0 for full criterion runs) keeps each case to about a second.
set -euo pipefail

bin=${1:?usage: gpu_bench.sh BENCH_EXECUTABLE [DEB_DIR] [criterion args...]}
shift
debs=""
if [[ $# -gt 0 && -d $1 ]]; then
    debs=$1
    shift
fi
[[ -x $bin ]] || { echo "gpu_bench.sh: $bin is not an executable (build it with cargo bench --bench pipeline --no-run)" >&2; exit 2; }

if [[ -n $debs ]]; then
    prefix=$(mktemp -d "${TMPDIR:-/tmp}/citrus-vk.XXXXXX")
    trap 'rm -rf "$prefix"' EXIT
    shopt -s nullglob
    pkgs=("$debs"/*.deb)
    [[ ${#pkgs[@]} -gt 0 ]] || { echo "gpu_bench.sh: no .deb files in $debs" >&2; exit 2; }
    for f in "${pkgs[@]}"; do
        dpkg-deb -x "$f" "$prefix"
    done
    libs=$(find "$prefix" -name 'libvulkan*.so*' -printf '%h\n' | sort -u | paste -sd:)
    export LD_LIBRARY_PATH="${libs}${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
    # Mesa's ICD files name their driver by absolute path: point them into the private folder.
    for icd in "$prefix"/usr/share/vulkan/icd.d/*.json; do
        sed -i "s#\"library_path\": \"/#\"library_path\": \"$prefix/#" "$icd"
        VK_ADD_DRIVER_FILES="${VK_ADD_DRIVER_FILES:+$VK_ADD_DRIVER_FILES:}$icd"
    done
    [[ -n ${VK_ADD_DRIVER_FILES:-} ]] && export VK_ADD_DRIVER_FILES
fi

# A driver installed outside the loader's search path (NVIDIA containers keep theirs here).
if [[ -z ${VK_DRIVER_FILES:-} && -z ${VK_ICD_FILENAMES:-} ]]; then
    for icd in /usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json; do
        [[ -f $icd ]] && export VK_ADD_DRIVER_FILES="${VK_ADD_DRIVER_FILES:+$VK_ADD_DRIVER_FILES:}$icd"
    done
fi

export CITRUS_BENCH_QUICK=${CITRUS_BENCH_QUICK:-1}
echo "gpu_bench.sh: $(date -u +%FT%TZ) on $(uname -n), $(nproc) CPUs"
echo "gpu_bench.sh: executable $bin"
if [[ -n $debs ]]; then
    echo "gpu_bench.sh: vulkan loader from $debs (LD_LIBRARY_PATH=$LD_LIBRARY_PATH)"
else
    echo "gpu_bench.sh: vulkan loader of the system: $(ldconfig -p 2>/dev/null | grep -m1 -o '/[^ ]*libvulkan.so.1' || echo none found)"
fi
echo "gpu_bench.sh: extra Vulkan drivers: ${VK_ADD_DRIVER_FILES:-none}"
echo "gpu_bench.sh: adapter selection: WGPU_BACKEND=${WGPU_BACKEND:-} WGPU_ADAPTER_NAME=${WGPU_ADAPTER_NAME:-} (unset: the high-performance adapter)"
exec "$bin" --bench "$@"
