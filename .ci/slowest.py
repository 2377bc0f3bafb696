"""The slowest tests of a nextest JUnit report, and the total: where the suite's time goes."""
import sys
import xml.etree.ElementTree as ET

cases = [
    (float(c.get("time", 0)), c.get("classname", ""), c.get("name", ""))
    for c in ET.parse(sys.argv[1]).iter("testcase")
]
cases.sort(reverse=True)
for seconds, binary, name in cases[:10]:
    print(f"{seconds:8.1f} s  {binary} {name}")
print(f"{len(cases)} tests, {sum(t for t, _, _ in cases):.0f} s of test time in all")
