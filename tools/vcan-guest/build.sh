#!/usr/bin/env bash
# Builds the initramfs of the SocketCAN test guest (Debian's kernel under qemu TCG).
#
#   build.sh --out DIR [--kernel-dir DIR] [--bin PATH]... [--file SRC:DEST]... [--run SCRIPT]
#
#   --out DIR         where initramfs.cpio.gz and vmlinuz are written (created)
#   --kernel-dir DIR  an unpacked Debian linux-image package (dpkg -x), default
#                     ${STEERPLANT_VCAN_DIR:-/var/cache/steerplant-vcan}/current (.ci/vcan-deps.sh)
#   --bin PATH        a host binary to put in the guest's /bin, with the shared libraries ldd
#                     lists for it (repeatable; the test binaries, steerplant, ...)
#   --file SRC:DEST   any other file, copied to DEST in the guest (repeatable; e.g. a DBC)
#   --run SCRIPT      the shell script the guest runs once vcan0 is up (as /guest/run.sh);
#                     its output goes to the serial console, its exit status is reported as
#                     "VCAN-GUEST exit N" before the guest powers off
#
# The guest holds busybox (static), can.ko, can-raw.ko, can-dev.ko and vcan.ko (dependencies
# resolved with modinfo, .ko.xz/.ko.zst decompressed here), cansend/candump/cangen from
# can-utils, and the given binaries. Prints the paths of the kernel and the initramfs.
set -euo pipefail

here=$(cd "$(dirname "$0")" && pwd)
out=
kdir=${STEERPLANT_VCAN_DIR:-/var/cache/steerplant-vcan}/current
run=
bins=()
files=()
while [ $# -gt 0 ]; do
    case "$1" in
        --out) out=$2; shift 2 ;;
        --kernel-dir) kdir=$2; shift 2 ;;
        --bin) bins+=("$2"); shift 2 ;;
        --file) files+=("$2"); shift 2 ;;
        --run) run=$2; shift 2 ;;
        -h|--help) sed -n '2,22p' "$0"; exit 0 ;;
        *) echo "build.sh: unknown argument $1" >&2; exit 2 ;;
    esac
done
[ -n "$out" ] || { echo "build.sh: --out DIR is required" >&2; exit 2; }

die() { echo "build.sh: $*" >&2; exit 1; }
vmlinuz=$(ls "$kdir"/boot/vmlinuz-* 2>/dev/null | head -n1) || true
[ -n "$vmlinuz" ] || die "no kernel in $kdir/boot (run .ci/vcan-deps.sh)"
kver=${vmlinuz##*/vmlinuz-}
mdir=$kdir/lib/modules/$kver
busybox=$(command -v busybox || true)
[ -x /bin/busybox ] && busybox=/bin/busybox
[ -n "$busybox" ] || die "busybox not found (apt-get install busybox-static)"
if ldd "$busybox" >/dev/null 2>&1; then die "$busybox is not static (install busybox-static)"; fi

mkdir -p "$out"
root=$(mktemp -d "$out/root.XXXXXX")
trap 'rm -rf "$root"' EXIT
mkdir -p "$root"/{bin,sbin,etc,proc,sys,dev,tmp,guest,lib/modules,usr/bin}
cp "$busybox" "$root/bin/busybox"
cp "$here/init" "$root/init"
chmod 755 "$root/init"

# Modules, dependencies first.
declare -A done_mod=()
order=()
find_mod() {
    local f
    f=$(find "$mdir/kernel" \( -name "$1.ko" -o -name "$1.ko.xz" -o -name "$1.ko.zst" -o -name "$1.ko.gz" \) | head -n1)
    if [ -z "$f" ]; then
        # Module names use - and _ interchangeably.
        local alt=${1//_/-}
        [ "$alt" = "$1" ] && alt=${1//-/_}
        f=$(find "$mdir/kernel" \( -name "$alt.ko" -o -name "$alt.ko.xz" -o -name "$alt.ko.zst" -o -name "$alt.ko.gz" \) | head -n1)
    fi
    echo "$f"
}
add_mod() {
    local name=$1 f deps d
    [ -n "${done_mod[$name]:-}" ] && return 0
    done_mod[$name]=1
    f=$(find_mod "$name")
    [ -n "$f" ] || die "module $name not in $mdir"
    local plain=$root/lib/modules/$name.ko
    case "$f" in
        *.ko.xz) xz -dc "$f" > "$plain" ;;
        *.ko.zst) zstd -qdc "$f" > "$plain" ;;
        *.ko.gz) gzip -dc "$f" > "$plain" ;;
        *) cp "$f" "$plain" ;;
    esac
    deps=$(modinfo -F depends "$plain" 2>/dev/null || /sbin/modinfo -F depends "$plain")
    for d in ${deps//,/ }; do add_mod "$d"; done
    order+=("$name")
}
for m in can can-raw can-dev vcan; do add_mod "$m"; done
printf '%s\n' "${order[@]}" > "$root/etc/modules.order"

# Binaries and their shared libraries (same paths as on the host).
copy_libs() {
    local lib
    for lib in $(ldd "$1" 2>/dev/null | awk '/=> \// { print $3 } /^\t\/[^ ]+ \(/ { print $1 }'); do
        [ -e "$root$lib" ] && continue
        mkdir -p "$root$(dirname "$lib")"
        cp -L "$lib" "$root$lib"
    done
}
add_bin() {
    local src=$1 dest=$root/bin/$(basename "$1")
    [ -x "$src" ] || die "binary $src not found or not executable"
    cp -L "$src" "$dest"
    # Debug info makes the initramfs (and its unpacking under TCG) much bigger.
    if command -v strip >/dev/null; then strip --strip-debug "$dest" 2>/dev/null || true; fi
    copy_libs "$src"
}
for b in cansend candump cangen; do
    p=$(command -v "$b" || true)
    [ -n "$p" ] || die "$b not found (apt-get install can-utils)"
    add_bin "$p"
done
for b in "${bins[@]}"; do add_bin "$b"; done
for spec in "${files[@]}"; do
    src=${spec%%:*}; dest=${spec#*:}
    [ -f "$src" ] || die "file $src not found"
    mkdir -p "$root$(dirname "$dest")"
    cp -L "$src" "$root$dest"
done
if [ -n "$run" ]; then
    cp "$run" "$root/guest/run.sh"
else
    printf '#!/bin/sh\necho "VCAN-GUEST no --run script given"\n' > "$root/guest/run.sh"
fi
chmod 755 "$root/guest/run.sh"
# A console node so that the kernel can give init a stdout before devtmpfs is mounted.
mknod -m 600 "$root/dev/console" c 5 1 2>/dev/null || true

(cd "$root" && find . -print0 | cpio --null -o -H newc --quiet) | gzip -1 > "$out/initramfs.cpio.gz"
cp "$vmlinuz" "$out/vmlinuz"
echo "kernel $out/vmlinuz ($kver)"
echo "initramfs $out/initramfs.cpio.gz ($(du -k "$out/initramfs.cpio.gz" | cut -f1) KiB; modules: ${order[*]})"
