#!/usr/bin/env bash
# ctest parity_listing: the parity entries come from the fixture root each ctest run is given.
# Usage: listing_test.sh PARITY_BUILD_DIR DEFAULT_ROOT. Runs ctest on the parity folder of the
# build (its own Testing/ log, not the calling run's) with other roots, then the default again.
set -euo pipefail
dir="$1" default_root="$2"
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
fail() { echo "parity_listing: $*"; exit 1; }
list() { ctest --test-dir "$dir" -N -R '^parity\.' | sed -n 's/^ *Test *#[0-9]*: //p'; }

# Another root with one case of an unregistered component: ctest lists exactly that case, and
# running it fails.
mkdir -p "$tmp/one/cases/alpha" "$tmp/none/cases"
echo '{"component": "no_such_component", "outputs": []}' > "$tmp/one/cases/alpha/case.json"
got="$(RIM_REFERENCE_DIR="$tmp/one" list)"
[ "$got" = "parity.alpha" ] || fail "root with one case lists '$got'"
if RIM_REFERENCE_DIR="$tmp/one" ctest --test-dir "$dir" -R '^parity\.alpha$' >"$tmp/log" 2>&1; then
  cat "$tmp/log"; fail "a case of an unregistered component passed"
fi
# A root without cases: one entry, parity.no_cases, and it fails.
got="$(RIM_REFERENCE_DIR="$tmp/none" list)"
[ "$got" = "parity.no_cases" ] || fail "root without cases lists '$got'"
if RIM_REFERENCE_DIR="$tmp/none" ctest --test-dir "$dir" -R '^parity\.' >"$tmp/log" 2>&1; then
  cat "$tmp/log"; fail "a run that checks no case passed"
fi
# After those runs the default root's cases are listed again (nothing cached), one entry each.
want="$(cd "$default_root/cases" && for c in *; do [ -f "$c/case.json" ] && echo "parity.$c"; done | sort)"
[ -n "$want" ] || fail "no cases under the default root $default_root"
got="$( (unset RIM_REFERENCE_DIR; list) | sort)"
[ "$got" = "$want" ] || fail "default root lists '$got', expected '$want'"
echo "parity_listing: ok ($(echo "$want" | wc -l) default cases; other roots listed and failed as expected)"
