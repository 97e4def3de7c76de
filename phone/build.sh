#!/usr/bin/env bash
# Builds ATI's phone agent (phone/agent) into target/phone/:
#   ati-agent-classes.jar  JVM classes, type-checked with javac against the compile-time stubs in
#                          phone/stubs (what this repository's tests push to the emulated phone);
#   ati-agent.jar          the jar a phone runs (classes.dex), only where the Android SDK's d8 and
#                          android.jar exist: ANDROID_HOME (or ANDROID_SDK_ROOT) with build-tools
#                          and platforms/android-NN.
#   wire-check/            the agent's protobuf code with a JVM test driver (tests/e2e/phone.rs).
# Usage: phone/build.sh [OUT]      (OUT defaults to target/phone)
set -euo pipefail
out=$(realpath -m "${1:-$(dirname "$0")/../target/phone}")
cd "$(dirname "$0")"
rm -rf "$out/stubs" "$out/classes"
mkdir -p "$out/stubs" "$out/classes"
command -v javac >/dev/null || { echo "phone/build.sh: javac not found (./dev setup installs openjdk-17-jdk-headless)" >&2; exit 1; }
# The stubs: compile-time only, never packaged.
javac -nowarn --release 11 -d "$out/stubs" $(find stubs -name '*.java' | sort)
javac -Xlint:all -Werror --release 11 -cp "$out/stubs" -d "$out/classes" $(find agent/src -name '*.java' | sort)
jar --create --file "$out/ati-agent-classes.jar" -C "$out/classes" .
rm -rf "$out/wire-check" && mkdir -p "$out/wire-check"
javac -Xlint:all -Werror --release 11 -cp "$out/stubs:$out/classes" -d "$out/wire-check" $(find agent/test -name '*.java' | sort)
echo "phone/build.sh: $out/ati-agent-classes.jar (type-checked against phone/stubs)"

sdk=${ANDROID_HOME:-${ANDROID_SDK_ROOT:-}}
d8=$(command -v d8 || true)
[ -z "$d8" ] && [ -n "$sdk" ] && d8=$(ls "$sdk"/build-tools/*/d8 2>/dev/null | sort -V | tail -1 || true)
platform=$([ -n "$sdk" ] && ls -d "$sdk"/platforms/android-* 2>/dev/null | sort -V | tail -1 || true)
if [ -n "$d8" ] && [ -n "$platform" ]; then
  # Against the real android.jar: the stubs must agree with the SDK, or this fails.
  rm -rf "$out/sdk-classes" && mkdir -p "$out/sdk-classes"
  javac --release 11 -cp "$platform/android.jar" -d "$out/sdk-classes" $(find agent/src -name '*.java' | sort)
  "$d8" --release --min-api 31 --lib "$platform/android.jar" --output "$out/ati-agent.jar" $(find "$out/sdk-classes" -name '*.class')
  echo "phone/build.sh: $out/ati-agent.jar (dex, for the phone)"
else
  echo "phone/build.sh: no d8/android.jar (set ANDROID_HOME to an SDK with build-tools and a platform) — the phone's dex jar was not built"
fi
